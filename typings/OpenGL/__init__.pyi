"""Type stubs for PyOpenGL (installed only in the Storm environment, .venv-storm): every attribute is Any."""
from typing import Any

def __getattr__(name: str) -> Any: ...
