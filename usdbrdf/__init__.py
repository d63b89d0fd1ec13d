"""usdbrdf: measured BRDFs to real-time USD material assets by homomorphic factorization.

Data flows one way: read (``formats``) → samples (``samples``) → factorize
(``factor``) → textures → USD → verify → report.
"""

from .errors import BrdfFormatError, InputError, UsdBrdfError
from .samples import MeasuredBrdf, SourceInfo

__version__ = "0.3.4"

__all__ = ["MeasuredBrdf", "SourceInfo", "UsdBrdfError", "InputError", "BrdfFormatError", "read", "__version__"]


def read(path, format=None, **options) -> MeasuredBrdf:
    """Read a measurement file (any registered format) into a :class:`MeasuredBrdf`."""
    from .formats import read_measurement

    return read_measurement(path, format, **options)
