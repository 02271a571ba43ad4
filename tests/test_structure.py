"""The package's structure, checked from its source (docs/architecture.md): imports point down the
layers, function-local imports only in the command-line layer, and every equation of the paper cited
as ``Eq. (n)`` where it is implemented."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "mgdepth"

ARCHITECTURE = Path(__file__).resolve().parents[1] / "docs" / "architecture.md"
# The command-line layer: the only one whose imports may sit inside functions (start-up time).
CLI_LAYER = ("mgdepth.cli", "mgdepth.__main__", "mgdepth.commands")


def _layer_rows() -> list[tuple[int, str, tuple[str, ...]]]:
    """(level, layer, modules) of each row of docs/architecture.md's layer table: the one layer table."""
    text = ARCHITECTURE.read_text(encoding="utf-8")
    table = text[text.index("<!-- layers:") :]
    rows = []
    for line in table.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) >= 3 and cells[0].isdigit():
            rows.append((int(cells[0]), cells[1], tuple(re.findall(r"`(mgdepth[\w.]*)`", cells[2]))))
        elif rows and not line.startswith("|"):
            break
    return rows


def _row_of(module: str, rows) -> tuple[int, str] | None:
    """The row whose longest module prefix holds ``module``."""
    best = None
    for level, layer, names in rows:
        for name in names:
            if (module == name or module.startswith(name + ".")) and (best is None or len(name) > best[2]):
                best = (level, layer, len(name))
    return None if best is None else best[:2]


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, ast.Module]:
    return {_module_name(p): ast.parse(p.read_text(encoding="utf-8")) for p in sorted(PACKAGE.rglob("*.py"))}


def _imports(tree: ast.Module, name: str, is_package: bool) -> list[tuple[str, int, bool]]:
    """(imported mgdepth module, line, inside a function) for every import in ``tree``."""
    found = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inside = in_function or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef)
            if isinstance(child, ast.Import):
                found.extend((a.name, child.lineno, in_function) for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                module = child.module or ""
                if child.level:  # relative: resolve against this module's package
                    base = name.split(".") if is_package else name.split(".")[:-1]
                    base = base[: len(base) - (child.level - 1)]
                    module = ".".join([*base, module] if module else base)
                found.append((module, child.lineno, in_function))
                found.extend((f"{module}.{a.name}", child.lineno, in_function) for a in child.names)
            visit(child, inside)

    visit(tree, False)
    return [(m, line, f) for m, line, f in found if m == "mgdepth" or m.startswith("mgdepth.")]


def _within(module: str, prefixes: tuple[str, ...]) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def _edges() -> list[tuple[str, str, int, bool]]:
    modules = _modules()
    edges = []
    for name, tree in modules.items():
        is_package = (PACKAGE / Path(*name.split(".")[1:]) / "__init__.py").is_file()
        for target, line, in_function in _imports(tree, name, is_package):
            if target in modules:  # names imported from a module (``from m import f``) are not modules
                edges.append((name, target, line, in_function))
    return edges


def test_the_layer_table_names_every_module_once():
    rows = _layer_rows()
    assert len(rows) >= 10, "docs/architecture.md's layer table was not found"
    named = [n for _, _, names in rows for n in names]
    assert len(named) == len(set(named)), "a module is named in two rows"
    unplaced = sorted(m for m in _modules() if _row_of(m, rows) is None)
    assert not unplaced, "modules in no row of docs/architecture.md's layer table:\n" + "\n".join(unplaced)


def test_imports_point_down_the_layers():
    """An edge may stay in its row or go to a lower level; never up, never to a sibling row of its level
    (function-local imports counted)."""
    rows = _layer_rows()
    bad = []
    for src, dst, line, _ in _edges():
        if dst == "mgdepth":  # the package itself: its version
            continue
        (src_level, src_layer), (dst_level, dst_layer) = _row_of(src, rows), _row_of(dst, rows)
        if dst_level > src_level or (dst_level == src_level and dst_layer != src_layer):
            bad.append(f"{src}:{line} ({src_layer}) imports {dst} ({dst_layer})")
    assert not bad, "imports against docs/architecture.md's layers:\n" + "\n".join(bad)


def test_the_layer_rule_catches_an_upward_import():
    rows = _layer_rows()
    inference, report = _row_of("mgdepth.inference.model", rows), _row_of("mgdepth.report.html", rows)
    training = _row_of("mgdepth.train.step", rows)
    assert report[0] > inference[0]  # inference importing report/ would point up
    assert training[0] == report[0] and training[1] != report[1]  # siblings: neither imports the other


def test_function_local_imports_only_in_the_command_line_layer():
    local = [
        f"{src}:{line} imports {dst} inside a function"
        for src, dst, line, in_function in _edges()
        if in_function and not _within(src, CLI_LAYER)
    ]
    assert not local, "imports belong at the top of library modules:\n" + "\n".join(local)


def test_module_imports_have_no_cycles():
    graph: dict[str, set[str]] = {}
    for src, dst, _, _ in _edges():  # function-local imports count: a cycle hidden in a function is one
        if src != dst:
            graph.setdefault(src, set()).add(dst)
    # A package's __init__ re-exporting its submodules is not a cycle with them.
    for src in graph:
        graph[src] = {d for d in graph[src] if not (src.startswith(d + ".") and d != "mgdepth")}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt) :] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            pytest.fail("import cycle: " + " -> ".join(cycle))


# --------------------------------------------------------------------------- the paper's equations

# Where each equation of the paper is implemented: (module path under src/mgdepth, function).
EQUATIONS = {
    1: ("losses.py", "total_generator_loss"),
    2: ("losses.py", "basic_loss"),
    3: ("geometry.py", "source_coordinates"),
    4: ("losses.py", "reconstruction_error"),
    5: ("losses.py", "smoothness_loss"),
    6: ("losses.py", "scale_consistency_loss"),
    7: ("geometry.py", "depth_consistency_pair"),
    8: ("losses.py", "masked_reconstruction_loss"),
    9: ("losses.py", "basic_loss"),
    10: ("losses.py", "discriminator_loss"),
    11: ("losses.py", "masked_gan_loss"),
    12: ("losses.py", "boolean_mask"),
    13: ("losses.py", "mask_processing"),
    14: ("losses.py", "mask_processing"),
    15: ("losses.py", "masked_gan_loss"),
    16: ("losses.py", "mask_processing"),
    17: ("losses.py", "masked_gan_loss"),
}


def _docstrings(path: Path) -> dict[str, str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return {
        n.name: ast.get_docstring(n) or ""
        for n in ast.walk(tree)
        if isinstance(n, ast.FunctionDef | ast.ClassDef)
    }


@pytest.mark.parametrize("number", sorted(EQUATIONS))
def test_each_equation_is_cited_where_it_is_implemented(number):
    module, function = EQUATIONS[number]
    docs = _docstrings(PACKAGE / module)
    assert function in docs, f"{module} has no {function}"
    assert f"Eq. ({number})" in docs[function], f"{module}:{function} does not cite Eq. ({number})"


def test_every_equation_is_implemented_somewhere():
    assert sorted(EQUATIONS) == list(range(1, 18))


def test_equations_are_cited_in_one_spelling():
    # "Eq. 3", "Eqs.", "(13)-(14)", "Eq. (11)/(15)": each equation is cited as "Eq. (n)", separately.
    other = re.compile(r"Eq\.\s*\d|Eqs\b|Eq\. \(\d+\)\s*[-–/]\s*\(?\d|\(\d{1,2}\)\s*[-–/]\s*\(\d{1,2}\)")
    bad = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
            if other.search(line):
                bad.append(f"{path.relative_to(SRC)}:{number}: {line.strip()}")
    assert not bad, "cite equations as 'Eq. (n)', one by one:\n" + "\n".join(bad)
