"""``db`` stores and exports but runs no pipeline stage: no db module imports, at its top or
inside a function, any of the pipeline's modules (views, unwrapping, visualisation, minutiae
extraction, registration, the runner and its stages); importing them all loads none either."""
from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PIPELINE = ("core.views", "core.unwrap", "core.visualize", "core.minutiae", "core.register",
            "core.fusion", "core.posenorm", "station")


def _pipeline(name: str) -> bool:
    return any(name == p or name.startswith(p + ".") for p in PIPELINE)


def test_no_db_module_imports_a_pipeline_module():
    found = []
    for path in sorted((REPO / "db").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            found += [f"{path.name}:{node.lineno} {n}" for n in names if _pipeline(n)]
    assert found == []


def test_db_modules_load_no_pipeline_module():
    modules = sorted(f"db.{p.stem}" for p in (REPO / "db").glob("*.py") if p.stem != "__init__")
    code = ("import importlib, json, sys\n"
            f"for m in {modules!r}: importlib.import_module(m)\n"
            "print(json.dumps(sorted(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    loaded = json.loads(out.stdout)
    assert "db.export" in loaded and "db.importer" in loaded
    assert [m for m in loaded if _pipeline(m)] == []
