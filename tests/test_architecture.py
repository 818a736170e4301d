"""The package rooms of docs/architecture: which package may import which (checked on the source, by AST).

``control/infra/`` is the one leaf below all four rooms (atomic writes, the typed TOML mechanism): every package
may import it (the one exception to the rules below: the top-level layout stays the user's, so it lives inside
``control/``), it imports nothing but the standard library, and ``control/__init__.py`` imports nothing, so using
it loads no control code."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# package -> top-level modules it must never import (shared/docs/architecture.md)
FORBIDDEN: dict[str, set[str]] = {
    "models": {"dms", "control", "bridge", "zenoh", "rerun"},
    "dms": {"control", "bridge", "zenoh", "rerun"},
    "control": {"dms", "models", "bridge", "torch", "zenoh", "rerun"},
}


LEAF = "control.infra"  # importable from every package


def imported_modules(path: Path) -> set[str]:
    """Dotted names of the modules ``path`` imports (``from a.b import c`` counts as ``a.b``)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
    return names


def _is_leaf(name: str) -> bool:
    return name == LEAF or name.startswith(LEAF + ".")


def imported_top_levels(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def test_checker_sees_imports(tmp_path: Path) -> None:
    src = tmp_path / "m.py"
    src.write_text("import torch.nn as nn\nfrom zenoh import ext\ndef f():\n    import rerun\nfrom . import x\n")
    assert imported_top_levels(src) == {"torch", "zenoh", "rerun"}


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_keeps_to_its_room(package: str) -> None:
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"no sources found for {package}"
    offences = {
        str(f.relative_to(ROOT)): sorted(
            m for m in imported_modules(f) if m.split(".")[0] in FORBIDDEN[package] and not _is_leaf(m)
        )
        for f in files
    }
    assert {k: v for k, v in offences.items() if v} == {}


def test_leaf_exception_is_only_the_leaf(tmp_path: Path) -> None:
    src = tmp_path / "m.py"
    src.write_text("from control.infra.atomic import atomic_write\nimport control.infra\nfrom control import loop\n")
    assert {m for m in imported_modules(src) if not _is_leaf(m)} == {"control"}



# ------------------------------------------------------------------ modules: the layering inside the packages
PACKAGES = ("models", "dms", "control", "bridge")


def project_modules() -> dict[str, Path]:
    """Dotted module name -> file, for every module of the four packages."""
    mods: dict[str, Path] = {}
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = f
    return mods


def _type_checking_only(tree: ast.Module) -> set[int]:
    """ids of the import nodes inside ``if TYPE_CHECKING:`` blocks (never executed)."""
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            skip.update(id(n) for child in node.body for n in ast.walk(child))
    return skip


def module_imports(path: Path, mods: dict[str, Path]) -> set[str]:
    """Project modules ``path`` imports at run time (lazy imports inside functions included);
    ``from pkg import sub`` counts as importing the submodule ``pkg.sub``."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    skip = _type_checking_only(tree)
    out: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name in mods)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            subs = {f"{node.module}.{a.name}" for a in node.names} & set(mods)
            out.update(subs)
            if len(subs) < len(node.names) and node.module in mods:
                out.add(node.module)
    return out


def import_graph() -> dict[str, set[str]]:
    mods = project_modules()
    return {name: module_imports(path, mods) - {name} for name, path in mods.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_cycle_finder_sees_a_circle() -> None:
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_circle_anywhere() -> None:
    """No module reaches itself through imports (the old bridge.cli <-> bridge.commands circle, for one)."""
    assert cycles(import_graph()) == []


def test_cli_subpackage_sits_above_the_processes() -> None:
    """bridge.cli parses command lines and calls the process entry points; nothing below it imports it,
    and inside it the demo calls command functions, never the parser (bridge.cli itself)."""
    graph = import_graph()
    cli = {m for m in graph if m == "bridge.cli" or m.startswith("bridge.cli.")}
    assert {"bridge.cli", "bridge.cli.commands", "bridge.cli.demo", "bridge.cli.__main__"} <= cli
    below = {m: sorted(deps & cli) for m, deps in graph.items() if m not in cli}
    assert {m: d for m, d in below.items() if d} == {}
    assert "bridge.cli" not in graph["bridge.cli.demo"] | graph["bridge.cli.commands"]
    assert "bridge.cli.demo" not in graph["bridge.cli.commands"]
    # the demo runs the three parts through their functions
    assert {"bridge.run_main", "bridge.controller_main", "control.cli"} <= graph["bridge.cli.demo"]


def test_both_children_watch_their_parent_through_one_helper() -> None:
    graph = import_graph()
    assert "bridge.process" in graph["bridge.vision_main"] and "bridge.process" in graph["bridge.controller_main"]
    assert "bridge.run_main" not in graph["bridge.vision_main"] | graph["bridge.controller_main"]


def test_test_tools_are_not_in_the_production_packages() -> None:
    from bridge.vision_node import VisionPublisher

    assert not (ROOT / "bridge" / "synthetic_vision.py").exists()
    assert (ROOT / "tests" / "synthetic_vision.py").exists()
    assert not hasattr(VisionPublisher, "put_raw")
    for pkg in PACKAGES:
        users = [str(f.relative_to(ROOT)) for f in (ROOT / pkg).rglob("*.py") if "tests" in imported_top_levels(f)]
        assert users == [], pkg


def test_one_run_session_and_one_source_rule() -> None:
    """``hmvfas dms`` and ``hmvfas vision`` both run dms.session; the SOURCE rule is dms.session.parse_source."""
    graph = import_graph()
    for front in ("dms.pipeline_cli", "bridge.vision_main", "bridge.run_main"):
        assert "dms.session" in graph[front], front
    text = {m: p.read_text(encoding="utf-8") for m, p in project_modules().items()}
    assert "parse_source(" in text["bridge.run_main"] and "parse_source(" in text["bridge.vision_main"]
    assert "run_session(" in text["bridge.vision_main"] and "run_session(" in text["dms.pipeline_cli"]
    assert "for item in pipe.run(" not in text["bridge.vision_main"]


def test_infra_is_a_standard_library_leaf() -> None:
    files = sorted((ROOT / "control" / "infra").rglob("*.py"))
    assert files, "no sources found for control/infra"
    allowed = set(sys.stdlib_module_names) | {"__future__"}
    offences = {
        str(f.relative_to(ROOT)): sorted(
            m for m in imported_modules(f) if m.split(".")[0] not in allowed and not _is_leaf(m)
        )
        for f in files
    }
    assert {k: v for k, v in offences.items() if v} == {}
    # importing the leaf runs control/__init__.py: it must import nothing
    assert imported_modules(ROOT / "control" / "__init__.py") == set()


def _closure(graph: dict[str, set[str]], start: str) -> set[str]:
    seen: set[str] = set()
    todo = [start]
    while todo:
        for dep in graph.get(todo.pop(), ()):
            if dep not in seen:
                seen.add(dep)
                todo.append(dep)
    return seen


def test_controller_process_never_loads_the_vision_package() -> None:
    """The controller decodes driver_state messages into the wire's own types (bridge.wire), so nothing it
    imports, directly or not, is in dms or models."""
    graph = import_graph()
    assert _closure({"a": {"b"}, "b": {"c"}, "c": set()}, "a") == {"b", "c"}
    reached = _closure(graph, "bridge.controller_main")
    assert "bridge.schema" in reached and "bridge.wire" in reached
    assert sorted(m for m in reached if m.split(".")[0] in ("dms", "models")) == []
    # and at run time (bridge.recording's lazy attributes included): a fresh interpreter importing the process
    code = "import sys, bridge.controller_main; print(sorted({m.split('.')[0] for m in sys.modules}))"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert {"dms", "models", "torch", "cv2"} & set(ast.literal_eval(out.stdout)) == set()


# ------------------------------------------------------------------ functions: short, or say why not
MAX_FUNCTION_LINES = 80
LONG_REASON = "Long because:"


def long_functions(path: Path, limit: int = MAX_FUNCTION_LINES) -> list[str]:
    """``name (lines)`` of each function or method in ``path`` longer than ``limit`` lines (from its ``def``
    to its last line) whose docstring does not give a reason with a line starting "Long because:"."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.end_lineno is not None:
            lines = node.end_lineno - node.lineno + 1
            doc = ast.get_docstring(node) or ""
            excused = any(line.strip().startswith(LONG_REASON) for line in doc.splitlines())
            if lines > limit and not excused:
                found.append(f"{node.name} ({lines})")
    return found


def test_length_checker_counts_lines_and_reads_the_reason(tmp_path: Path) -> None:
    body = "".join(f"    x{i} = {i}\n" for i in range(5))
    src = tmp_path / "m.py"
    src.write_text(
        f"def short():\n{body}\n"
        f"def long():\n    '''Does it.'''\n{body}{body}\n"
        f"def excused():\n    '''Does it.\n\n    Long because: one table.'''\n{body}{body}\n"
    )
    assert long_functions(src, limit=10) == ["long (12)"]
    assert long_functions(src, limit=12) == []


def test_no_function_over_the_length_limit_without_a_reason() -> None:
    """No function of the four packages is over 80 lines unless its docstring says why ("Long because: ...")."""
    offences = {
        str(f.relative_to(ROOT)): found
        for pkg in PACKAGES
        for f in sorted((ROOT / pkg).rglob("*.py"))
        if (found := long_functions(f))
    }
    assert offences == {}


# ------------------------------------------------------------------ argparse only in the CLI layer
# The CLI layer: the modules that parse command lines and turn them into typed options for the process code.
CLI_LAYER_PACKAGES = ("bridge.cli",)  # the `hmvfas` parser, its sub-commands, the shared argument groups, options
CLI_LAYER_MODULES = {
    "control.cli": "hmvfas simulate / sweep / boundary",
    "control.suite.cli": "hmvfas scenarios",
    "dms.pipeline_cli": "hmvfas dms, and SOURCE's options shared with vision and run",
    "dms.eval.cli": "hmvfas eval",
    "models.convert": "python -m models.convert (a tool of its own)",
    "models.native": "python -m models.native (builds the native kernels)",
    "models.path_choice": "python -m models.path_choice (prints or clears the face-path cache)",
    "bridge.recording.screenshot": "python -m bridge.recording.screenshot (a tool of its own)",
    "bridge.auth": "hmvfas auth init and --auth (to move into bridge.cli with its credentials code apart)",
}


def in_cli_layer(module: str) -> bool:
    return module in CLI_LAYER_MODULES or any(
        module == p or module.startswith(p + ".") for p in CLI_LAYER_PACKAGES
    )


def test_argparse_only_in_the_cli_layer() -> None:
    """Process code takes typed options (ControlOptions, VisionOptions, RunOptions, RecordingConfig, ...) built in
    the CLI layer; no other module imports argparse (an ``argparse.Namespace`` never reaches it)."""
    assert in_cli_layer("bridge.cli.options") and in_cli_layer("dms.eval.cli") and not in_cli_layer("bridge.climb")
    users = sorted(
        name
        for name, path in project_modules().items()
        if "argparse" in {m.split(".")[0] for m in imported_modules(path)}
    )
    assert [m for m in users if not in_cli_layer(m)] == []
    assert {"bridge.cli.options", "bridge.cli.commands"} <= set(users)
    for main in ("bridge.controller_main", "bridge.vision_main", "bridge.run_main", "bridge.recording.config"):
        assert main not in users, main


# ------------------------------------------------------------------ imports at the top, lazy ones say why
LAZY_MARK = "# lazy:"


def unexplained_lazy_imports(path: Path) -> list[str]:
    """``line: module`` of each import inside a function of ``path`` that is of the standard library or numpy
    (never worth deferring), or has no ``# lazy: why`` comment on its lines or above its block of imports."""
    text = path.read_text(encoding="utf-8")
    lines = text.splitlines()
    tree = ast.parse(text, filename=str(path))
    found = []
    for fn in ast.walk(tree):
        if not isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
            continue
        imports = [n for n in ast.walk(fn) if isinstance(n, ast.Import | ast.ImportFrom)]
        starts = {n.lineno: n for n in imports}
        for n in imports:
            module = n.names[0].name if isinstance(n, ast.Import) else (n.module or "")
            if module.split(".")[0] in sys.stdlib_module_names or module.split(".")[0] == "numpy":
                found.append(f"{n.lineno}: {module} (standard library or numpy: import it at the top)")
                continue
            first = n.lineno
            while first - 1 >= 1:  # up through the block of imports this one belongs to
                above = [m for m in starts.values() if m.end_lineno == first - 1]
                if not above:
                    break
                first = above[0].lineno
            block = lines[first - 1 : n.end_lineno or n.lineno]  # its block of imports, down to this one
            if not any(LAZY_MARK in line for line in [*block, lines[first - 2] if first >= 2 else ""]):
                found.append(f"{n.lineno}: {module}")
    return found


def test_lazy_import_checker(tmp_path: Path) -> None:
    src = tmp_path / "m.py"
    src.write_text(
        "def f():\n    # lazy: loads torch\n    import torch\n    from models.x import y\n\n"
        "def g():\n    import json\n    import rerun  # lazy: optional\n    import cv2\n    x = 1\n    import zenoh\n"
    )
    want = ["7: json (standard library or numpy: import it at the top)", "11: zenoh"]  # cv2: rerun's block
    assert unexplained_lazy_imports(src) == want


def test_imports_inside_functions_say_why() -> None:
    """Imports sit at the top of a module; one inside a function defers a heavy or optional package (torch, cv2,
    zenoh, rerun, matplotlib, pyarrow, dask, scipy ...: directly or through the project module it imports) or
    keeps a command line's start-up short, and says so with a ``# lazy: why`` comment."""
    offences = {
        str(f.relative_to(ROOT)): found
        for pkg in PACKAGES
        for f in sorted((ROOT / pkg).rglob("*.py"))
        if (found := unexplained_lazy_imports(f))
    }
    assert offences == {}
