"""Package build. With ECU_RUNTIME_COMPILE=1 the per-step path (`COMPILED_MODULES` of
ecu_runtime/compiled.py) is compiled with mypyc: the replay loop 7.98 times as fast, the whole
`ecu-runtime replay` with its read 3.85 times (bench/compiled_speedup.py, docs/performance.md);
otherwise, and by default, the package is pure Python. The compiled modules are the same source,
type-checked by mypy as they build (tools/test-compiled.sh)."""

import os
import runpy
from pathlib import Path

from mypyc.build import mypycify
from setuptools import setup


def compiled_extensions() -> list:
    if os.environ.get("ECU_RUNTIME_COMPILE") != "1":
        return []
    # compiled.py imports only the standard library, so it runs here without the package's deps.
    listed = runpy.run_path(str(Path(__file__).parent / "ecu_runtime" / "compiled.py"))["COMPILED_MODULES"]
    return mypycify(
        [name.replace(".", "/") + ".py" for name in listed], opt_level="3", group_name="ecu_runtime"
    )


setup(ext_modules=compiled_extensions())
