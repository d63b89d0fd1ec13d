"""Render a USD stage with Hydra Storm: ``usdbrdf/verify/storm_render.py``, run from the repository.

    .venv-storm/bin/python scripts/storm_render.py STAGE OUT.exr [--size 256] [--no-glslfx]

See that file; it runs in the Storm environment (``bash scripts/setup.sh --storm``), where usdbrdf itself is
not installed, so it is run by path, not imported.
"""

import runpy
from pathlib import Path

runpy.run_path(str(Path(__file__).resolve().parents[1] / "usdbrdf" / "verify" / "storm_render.py"), run_name="__main__")
