"""Type stubs for the materialx package's compiled modules (pyright cannot read them): every attribute is Any."""

from typing import Any

def __getattr__(name: str) -> Any: ...
