"""The package's layers, read from every module's imports (module level and inside functions) with ``ast``.

``LAYERS`` is the one table: the test below checks every module of ``src/sitepose`` against it, and
``docs/architecture.md`` prints it (checked here too, so the page cannot drift from the code).
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
ARCH = Path(__file__).resolve().parents[1] / "docs" / "architecture.md"
ESTIMATORS = ("markers", "keypoints", "imu", "lidar", "ergonomics", "safety")

# layer -> (the packages in it, the layers it may import besides itself). Bottom first.
LAYERS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "base": (("sitepose", "sitepose.errors"), ()),
    "core": (("sitepose.core",), ("base",)),
    "io": (("sitepose.io",), ("base", "core")),
    **{e: ((f"sitepose.{e}",), ("base", "core", "io")) for e in ESTIMATORS},
    "synthetic": (("sitepose.synthetic",), ("base", "core", "io")),
    "viz": (("sitepose.viz",), ("base", "core", "io", *ESTIMATORS, "synthetic")),
    "studies": (("sitepose.studies",), ("base", "core", "io", *ESTIMATORS, "synthetic", "viz")),
    "demo": (("sitepose.demo",), ("base", "core", "io", *ESTIMATORS, "synthetic", "viz", "studies")),
    # The applications over the estimators: the live view (it follows and joins their outputs) and the batch
    # runner (it runs the commands the CLI registers with it, so it imports no stage).
    "view": (("sitepose.view",), ("base", "core", "io", *ESTIMATORS)),
    "batch": (("sitepose.batch",), ("base", "core", "io")),
    "cli": (("sitepose.cli",), ("base", "core", "io", *ESTIMATORS, "synthetic", "viz", "studies", "demo", "view",
                                "batch")),
}

# Third-party packages ``core`` may import at module level; inside a function it may also import these.
CORE_THIRD_PARTY = {"numpy", "scipy"}
CORE_LAZY = {"cv2"}  # distortion (core.camera)


def layer_of(module: str) -> str | None:
    """The layer of a dotted module name (the longest package prefix in ``LAYERS``)."""
    best, best_len = None, -1
    for layer, (packages, _) in LAYERS.items():
        for p in packages:
            if (module == p or module.startswith(p + ".")) and len(p) > best_len and (p != "sitepose" or module == p):
                best, best_len = layer, len(p)
    return best


def imports_of(source: str, module: str, is_package: bool = False) -> list[tuple[str, int, bool]]:
    """Every import of a module's source: (dotted name, line, at module level?).

    ``from a import b`` counts as importing ``a.b`` (it may be a submodule: ``from sitepose import lidar``), and
    relative imports are resolved against ``module``.
    """
    tree = ast.parse(source)
    top = {id(n) for n in tree.body}
    for n in tree.body:  # module-level code under if/try counts as module level too
        if isinstance(n, (ast.If, ast.Try)):
            top |= {id(m) for m in ast.walk(n)}
    pkg = module if is_package else module.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno, id(node) in top) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = pkg.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1])
                name = f"{base}.{node.module}" if node.module else base
            else:
                name = node.module or ""
            if name.startswith("sitepose"):
                out += [(f"{name}.{a.name}", node.lineno, id(node) in top) for a in node.names]
            else:
                out.append((name, node.lineno, id(node) in top))
    return out


def check_module(module: str, source: str, is_package: bool = False) -> list[str]:
    """The layer violations of one module, one line each (empty when it keeps to its layer)."""
    own = layer_of(module)
    if own is None:
        return [f"{module}: in no layer of LAYERS"]
    allowed = {own, *LAYERS[own][1]}
    stdlib = set(sys.stdlib_module_names) | {"__future__"}
    problems = []
    for name, line, at_top in imports_of(source, module, is_package):
        if name.startswith("sitepose"):
            # `from sitepose import __version__`: not a package of its own, so the layer of what holds it.
            target = layer_of(name) or layer_of(name.rpartition(".")[0])
            if target not in allowed:
                problems.append(f"{module}:{line}: imports {name} (layer {target}); {own} may import "
                                f"{', '.join(sorted(allowed))}")
        elif own == "core":
            top_name = name.partition(".")[0]
            ok = top_name in stdlib or top_name in CORE_THIRD_PARTY or (not at_top and top_name in CORE_LAZY)
            if not ok:
                where = "at module level" if at_top else "in a function"
                problems.append(f"{module}:{line}: imports {name} {where}; core imports only NumPy/SciPy "
                                f"(and {', '.join(sorted(CORE_LAZY))} inside a function)")
    for node in ast.walk(ast.parse(source)):  # a string import would bypass the table
        if isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) in (
                "import_module", "__import__"):
            problems.append(f"{module}:{node.lineno}: imports a module by name at run time; import it instead")
    return problems


def all_modules(root: Path = SRC) -> list[tuple[str, Path, bool]]:
    out = []
    for p in sorted((root / "sitepose").rglob("*.py")):
        parts = p.relative_to(root).with_suffix("").parts
        is_package = parts[-1] == "__init__"
        out.append((".".join(parts[:-1] if is_package else parts), p, is_package))
    return out


def test_every_module_keeps_to_its_layer():
    modules = all_modules()
    assert len(modules) > 90  # the whole tree was read
    problems = [msg for m, p, pkg in modules for msg in check_module(m, p.read_text(), pkg)]
    assert problems == [], "\n".join(problems)


@pytest.mark.parametrize(("module", "source", "expected"), [
    ("sitepose.lidar.new", "from sitepose.keypoints.predict import Predictor\n", "layer keypoints"),
    ("sitepose.lidar.new", "def f():\n    import sitepose.synthetic.images\n", "layer synthetic"),
    ("sitepose.markers.new", "from sitepose import viz\n", "layer viz"),
    ("sitepose.markers.new", "from ..studies import markers_sensitivity\n", "layer studies"),
    ("sitepose.synthetic.new", "from sitepose.ergonomics.mocap import to_coco3d\n", "layer ergonomics"),
    ("sitepose.core.new", "from sitepose.io.results import write_json_atomic\n", "layer io"),
    ("sitepose.core.new", "import cv2\n", "cv2 at module level"),
    ("sitepose.core.new", "def f():\n    import torch\n", "torch in a function"),
    ("sitepose.io.new", "from sitepose.markers.rig import Rig\n", "layer markers"),
    ("sitepose.studies.new", "from sitepose.cli.main import app\n", "layer cli"),
    ("sitepose.newpkg.mod", "import numpy\n", "in no layer"),
    ("sitepose.cli.new", "import importlib\nimportlib.import_module('sitepose.demo.lidar')\n", "by name at run time"),
])
def test_checker_catches_a_planted_forbidden_import(module, source, expected):
    problems = check_module(module, source)
    assert len(problems) == 1 and expected in problems[0], problems


def test_checker_catches_a_forbidden_import_planted_in_a_copy_of_the_tree(tmp_path):
    import shutil

    shutil.copytree(SRC / "sitepose", tmp_path / "sitepose")
    planted = tmp_path / "sitepose" / "lidar" / "planted.py"
    planted.write_text('"""Planted."""\n\n\ndef f():\n    from sitepose.studies.lidar_scene import random_scene\n'
                       '    return random_scene\n')
    problems = [msg for m, p, pkg in all_modules(tmp_path) for msg in check_module(m, p.read_text(), pkg)]
    assert problems == ["sitepose.lidar.planted:5: imports sitepose.studies.lidar_scene.random_scene (layer "
                        "studies); lidar may import base, core, io, lidar"]


@pytest.mark.parametrize(("module", "source"), [
    ("sitepose.lidar.new", "from sitepose.lidar.kernels import box_distances\nfrom sitepose.core.body import "
                           "MachineBody\nfrom sitepose.io.results import write_json_atomic\nimport open3d\n"),
    ("sitepose.core.new", "import numpy as np\nfrom scipy.optimize import least_squares\nfrom . import body\n"
                          "def f():\n    import cv2\n"),
    ("sitepose.demo.new", "from sitepose.studies.imu_compare import compare_trajectory\nfrom sitepose import "
                          "__version__\n"),
    ("sitepose.synthetic.new", "from sitepose.errors import InputError\nfrom .render import SceneRenderer\n"),
])
def test_checker_accepts_what_the_table_allows(module, source):
    assert check_module(module, source) == []


def layers_table_markdown() -> str:
    """The table of ``LAYERS`` as docs/architecture.md prints it."""
    rows = ["| layer | packages | may import (besides itself) |", "|---|---|---|"]
    for layer, (packages, allowed) in LAYERS.items():
        rows.append(f"| {layer} | {', '.join(f'`{p}`' for p in packages)} | {', '.join(allowed) or '-'} |")
    return "\n".join(rows)


def test_architecture_page_prints_the_table():
    text = ARCH.read_text()
    m = re.search(r"<!-- layers:begin -->\n(.*?)\n<!-- layers:end -->", text, re.S)
    assert m, "docs/architecture.md: the layers table markers are missing"
    assert m.group(1).strip() == layers_table_markdown(), (
        "docs/architecture.md: the layers table differs from tests/test_layers.py LAYERS; paste:\n"
        + layers_table_markdown())


def _loaded_after(code: str, heavy: tuple[str, ...]) -> list[str]:
    probe = (f"import sys; {code}; print(','.join(m for m in {heavy!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    return [m for m in out.stdout.strip().split(",") if m]


HEAVY = ("torch", "open3d", "mediapipe", "pupil_apriltags", "apriltag", "cv2", "trimesh", "pyrender", "matplotlib")


def test_core_imports_numpy_scipy_only():
    mods = [m for m, _, _ in all_modules() if m.startswith("sitepose.core")]
    assert "sitepose.core.camera" in mods and "sitepose.core.body" in mods
    assert _loaded_after("import " + ", ".join(mods), HEAVY + ("yaml", "pydantic")) == []


def test_score_reba_is_light():
    assert _loaded_after("from sitepose.ergonomics import score_reba", HEAVY) == []
