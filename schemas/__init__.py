"""The wire contract of wastedepth: one pydantic model per message, installed as ``wastedepth.schemas``."""
