"""Type stubs for usd-core's pxr package (compiled modules pyright cannot read): every attribute is Any."""
