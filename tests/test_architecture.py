"""The layer contract (tools/check_imports.py) holds, it catches what it should, and the CLI's
parser starts without the heavy libraries."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
import check_imports  # noqa: E402

HEAVY = ("jax", "torch", "matplotlib", "dask", "distributed", "fastapi", "nets")


def test_layer_contract_holds():
    problems, stats = check_imports.check(ROOT)
    assert problems == []
    assert stats["modules"] > 40 and stats["function_local"] > 0


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, src in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(src)
    return tmp_path


def test_contract_catches_violations(tmp_path):
    root = _tree(tmp_path, {
        "moth_ocp/__init__.py": "from .model import f\n",
        "moth_ocp/model/__init__.py": "from ._m import f\n",
        "moth_ocp/model/_m.py": "def f():\n    from ..integrate import g  # upward, function-local\n",
        "moth_ocp/integrate/__init__.py": "from ._s import g\n",
        "moth_ocp/integrate/_s.py": "from ..model._m import f\nfrom .. import f as h\ng = 1\n",
        "moth_ocp/data/__init__.py": "x = 1\n",
        "moth_ocp/inference/__init__.py": "def load():\n    from nets._io import x\n",
        "nets/__init__.py": "def h():\n    import moth_ocp.data\n",
        "nets/_io.py": "x = 1\n",
        "tests/test_x.py": "from moth_ocp.model._m import f\n",
    })
    problems, _ = check_imports.check(root)
    text = "\n".join(problems)
    assert "layer 'model' must not import layer 'integrate'" in text
    assert "(function-local)" in text
    assert "private module moth_ocp.model._m of layer 'model'" in text
    assert "top-level moth_ocp package" in text
    assert "private nets module nets._io" in text
    assert "layer 'nets' must not import layer 'data'" in text
    assert "import cycle" in text
    assert "test imports the private module moth_ocp.model._m" in text


@pytest.mark.parametrize("argv", [["--help"], ["generate", "--help"], ["train", "--help"]])
def test_cli_help_loads_no_heavy_library(argv):
    code = (f"import sys\nfrom moth_ocp.cli import main\n"
            f"try:\n    main({argv!r})\nexcept SystemExit:\n    pass\n"
            f"print('LOADED=' + ','.join(m for m in {HEAVY!r} if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "LOADED="
