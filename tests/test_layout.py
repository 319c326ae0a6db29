"""The shape a newcomer relies on, checked: no import circle, concrete backends known only to the
composition root (the myod.cli package), the loop's step short enough to read, no function over 60 lines."""

from __future__ import annotations

import ast

import pytest

from conftest import REPO

PACKAGES = ("myod", "drivers", "sim_backend")
COMPOSITION_ROOT = "myod.cli"  # the one package that wires concrete backends, Zenoh and recording together


def modules() -> dict[str, ast.Module]:
    found = {}
    for package in PACKAGES:
        for path in (REPO / package).rglob("*.py"):
            name = ".".join(path.relative_to(REPO).with_suffix("").parts).removesuffix(".__init__")
            found[name] = ast.parse(path.read_text())
    return found


def imports(tree: ast.Module, known: set[str]) -> set[str]:
    """The project modules a module imports anywhere (in functions and TYPE_CHECKING blocks too)."""
    out = set()
    for node in ast.walk(tree):
        names = ([node.module] + [f"{node.module}.{a.name}" for a in node.names]
                 if isinstance(node, ast.ImportFrom) and node.module else
                 [a.name for a in node.names] if isinstance(node, ast.Import) else [])
        out.update(n for n in names if n in known)
    return out


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every import circle (Tarjan's strongly connected components of more than one module)."""
    index, low, stack, on, found, counter = {}, {}, [], set(), [], [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in graph:
        if v not in index:
            visit(v)
    return found


def test_cycles_finds_a_known_circle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_circle():
    found = modules()
    graph = {name: {d for d in imports(tree, set(found)) if d != name} for name, tree in found.items()}
    assert cycles(graph) == []


def test_only_the_composition_root_imports_a_concrete_backend():
    found = modules()
    concrete = {n for n in found if n.startswith(("drivers", "sim_backend"))}
    offenders = {name: sorted(imports(tree, concrete)) for name, tree in found.items()
                 if name.startswith("myod") and not (name == COMPOSITION_ROOT or name.startswith(COMPOSITION_ROOT + "."))
                 and imports(tree, concrete)}
    assert offenders == {}


def functions(tree: ast.Module):
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield node, node.end_lineno - node.lineno + 1


def test_the_loop_step_reads_as_its_docstring_says():
    tree = modules()["myod.control.loop"]
    step = next(n for n, _ in functions(tree) if n.name == "step")
    assert step.end_lineno - step.lineno + 1 <= 25
    assert "read -> controller -> safety -> write" in ast.get_docstring(step)


@pytest.mark.parametrize("package", PACKAGES + ("tools",))
def test_no_function_over_60_lines(package):
    long = []
    for path in (REPO / package).rglob("*.py"):
        long += [f"{path.relative_to(REPO)}:{n.lineno} {n.name} ({size} lines)"
                 for n, size in functions(ast.parse(path.read_text())) if size > 60]
    assert long == []


def test_the_configuration_reference_is_generated_from_the_models():
    """docs/configuration.md's key tables are tools/config_reference.py's output for the models as they
    are: a field added, renamed or re-described without regenerating fails here."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("config_reference", REPO / "tools" / "config_reference.py")
    reference = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(reference)
    text = (REPO / "docs" / "configuration.md").read_text()
    assert reference.written(text) == text, "run: python tools/config_reference.py --write docs/configuration.md"
    generated = reference.reference()
    for key in ("`dep.kappa`", "`safety.over_tension_level`", "`backend.options.host_timeout_ms`",
                "`muscles[].calibration.spring_max_m`", "`backend.options.motor_board.winch_radius_m`"):
        assert key in generated, key
    assert "|  |\n" not in generated  # every key has a meaning
