"""Typed artifact schemas shared by stages (Arrow schemas, see pipeline.schema)."""
