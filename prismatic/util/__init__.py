"""Small helpers every layer may use; this folder imports nothing else of ``prismatic``."""
