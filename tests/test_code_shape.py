"""The code's shape: no source file over 600 lines and no function over 80,
so that a newcomer reads either in one sitting (the packages, the
benchmarks, the scripts' Python and the tests)."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCES = [p for folder in ('ros2_ws/src', 'benchmarks', 'tests', 'docs/examples')
           for p in (ROOT / folder).rglob('*.py')]


def test_no_file_over_600_lines_and_no_function_over_80():
    assert len(SOURCES) > 50
    long_files = [f'{p.relative_to(ROOT)}: {n} lines' for p in SOURCES
                  if (n := len(p.read_text().splitlines())) > 600]
    long_functions = [
        f'{p.relative_to(ROOT)}:{f.lineno} {f.name}: {f.end_lineno - f.lineno + 1} lines'
        for p in SOURCES for f in ast.walk(ast.parse(p.read_text()))
        if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
        and f.end_lineno - f.lineno + 1 > 80]
    assert not long_files and not long_functions, long_files + long_functions
