STAGES = ["toyproj.stages"]
