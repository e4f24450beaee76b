"""Run every benchmark of bench/ in one process and print their tables."""

import importlib.util
import sys
from pathlib import Path

here = Path(__file__).resolve().parent
for path in sorted(here.glob("bench_*.py")):
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[path.stem] = module
    spec.loader.exec_module(module)
    print(f"== {path.name}")
    module.main()
    print()
