"""Tests of scripts/import_graph.py: the package's imports have no cycle and the data layer never imports eval."""

import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "import_graph.py"
spec = importlib.util.spec_from_file_location("import_graph", SCRIPT)
import_graph = importlib.util.module_from_spec(spec)
spec.loader.exec_module(import_graph)

PACKAGE_DIR = SCRIPT.parents[1] / "dacsac_lite"
# `classroom grade` registers its CLI from classroom.py, whose helpers grading.py uses (deferred imports, issue 21)
KNOWN_CYCLES: list[list[str]] = []


@pytest.fixture(scope="module")
def graph():
    return import_graph.import_graph(PACKAGE_DIR)


def test_no_import_cycle(graph):
    assert import_graph.find_cycles(graph) == KNOWN_CYCLES


def test_data_never_imports_eval(graph):
    assert import_graph.data_to_eval(graph) == []


def test_the_shape_checker_imports_nothing_from_the_package(graph):
    assert graph["dacsac_lite.shapes"] == {}  # every module, the data layer included, may use it


def test_the_readers_take_their_frame_helpers_from_data_frame(graph):
    for reader in ("kitti", "cityscapes", "waymo"):
        deps = graph[f"dacsac_lite.data.{reader}"]
        assert "dacsac_lite.data.frame" in deps and "dacsac_lite.data.prepare" not in deps
    assert graph["dacsac_lite.data.prepare"]["dacsac_lite.data.kitti"]  # the CLI imports its readers at the top


def test_finds_a_cycle_an_arrow_and_deferred_imports(tmp_path):
    pkg = tmp_path / "dacsac_lite"
    (pkg / "data").mkdir(parents=True)
    (pkg / "eval").mkdir()
    for init in (pkg, pkg / "data", pkg / "eval"):
        (init / "__init__.py").write_text("")
    (pkg / "data" / "a.py").write_text("from dacsac_lite.data import b\n")
    (pkg / "data" / "b.py").write_text("def f():\n    from . import a\n    import dacsac_lite.eval.m\n")
    (pkg / "eval" / "m.py").write_text("from dacsac_lite.data.a import thing\nimport os\n")
    graph = import_graph.import_graph(pkg)
    assert graph["dacsac_lite.data.a"] == {"dacsac_lite.data.b": True}
    assert graph["dacsac_lite.data.b"] == {"dacsac_lite.data.a": False, "dacsac_lite.eval.m": False}
    assert graph["dacsac_lite.eval.m"] == {"dacsac_lite.data.a": True}
    assert import_graph.find_cycles(graph) == [["dacsac_lite.data.a", "dacsac_lite.data.b", "dacsac_lite.eval.m"]]
    assert import_graph.data_to_eval(graph) == [("dacsac_lite.data.b", "dacsac_lite.eval.m")]
    assert import_graph.main([str(pkg)]) == 1
