"""`pip install .` gives a complete package: the quick start of docs/api.md runs from the installed copy."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_installed_package_runs_the_quick_start(tmp_path: Path) -> None:
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                    "--target", str(target), str(REPO)], check=True, capture_output=True, text=True)
    # the installed copy holds every subpackage as real files (the symlinks of the checkout are resolved)
    for sub in ("pipeline", "stages", "datasets", "schemas", "algorithms"):
        assert (target / "statemerge" / sub / "__init__.py").is_file(), sub
    quick = re.findall(r"```python\n(.*?)```", (REPO / "docs" / "api.md").read_text(), flags=re.S)[0]
    code = "import statemerge, sys\nassert statemerge.__file__.startswith(sys.argv[1]), statemerge.__file__\n" + quick
    p = subprocess.run([sys.executable, "-c", code, str(target)], cwd=tmp_path, capture_output=True, text=True,
                       env={"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)})
    assert p.returncode == 0, p.stderr
    assert "Trace(steps=200" in p.stdout
