"""The package's structure: no import cycles, stages talk through contracts, one registry per extension point."""

from __future__ import annotations

import ast
import importlib
import sys
import textwrap
from pathlib import Path

import pytest

import registration
from registration.backends import BACKENDS
from registration.io.formats import FORMATS
from registration.registry import Registry
from registration.solvers import VARIANTS
from registration.types import RegistrationError
from registration.weighting import KERNELS

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "registration"
REGISTRIES = {"kernel": KERNELS, "variant": VARIANTS, "backend": BACKENDS, "cloud format": FORMATS}


# ----------------------------------------------------------------------------- imports
def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING"
    )


def _imports(path: Path, modules: set[str]) -> set[str]:
    """Modules of the package imported by ``path`` (at module level or inside functions), except
    under ``if TYPE_CHECKING:``. ``from pkg import name`` counts as ``pkg.name`` when that is a
    module, else as ``pkg`` (its ``__init__``)."""
    me = _module_name(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    out: set[str] = set()

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                for sub in child.orelse:
                    visit(sub)
                continue
            if isinstance(child, ast.Import):
                out.update(a.name for a in child.names if a.name in modules)
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = package.split(".")
                    base = base[: len(base) - (child.level - 1)]
                    target = ".".join(base + ([child.module] if child.module else []))
                else:
                    target = child.module or ""
                for a in child.names:
                    sub = f"{target}.{a.name}"
                    if sub in modules:
                        out.add(sub)
                    elif target in modules:
                        out.add(target)
            visit(child)

    visit(ast.parse(path.read_text()))
    out.discard(me)
    return out


def _find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of a directed graph (depth-first search), or None."""
    state: dict[str, int] = {}  # 1: on the stack, 2: done
    stack: list[str] = []

    def dfs(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph.get(m, ())):
            if state.get(n) == 1:
                return stack[stack.index(n):] + [n]
            if n not in state and (found := dfs(n)):
                return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (found := dfs(m)):
            return found
    return None


def test_the_cycle_finder_finds_cycles():
    assert _find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_no_import_cycle_in_the_package():
    files = sorted(PKG.rglob("*.py"))
    modules = {_module_name(f) for f in files}
    graph = {_module_name(f): _imports(f, modules) for f in files}
    assert "registration.backends" in graph["registration.icp.loop"]  # the walk sees the imports
    assert "registration.icp.criteria" in graph["registration.backends.native"]
    cycle = _find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_importing_the_package_loads_no_heavy_library():
    import subprocess

    heavy = ("open3d", "laspy", "rerun", "matplotlib", "pandas", "dask")
    code = f"import sys, registration, registration.io; print(sorted(m for m in {heavy!r} if m in sys.modules))"

    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "[]", out.stdout


# ----------------------------------------------------------------------------- contracts
def _calls(tree: ast.AST, names: tuple[str, ...]):
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in names:
            yield node


def test_no_capability_probing_on_backends():
    """The loop asks a backend nothing with ``hasattr`` / ``getattr``: the contract says what it has."""
    for path in PKG.rglob("*.py"):
        for call in _calls(ast.parse(path.read_text()), ("hasattr", "getattr")):
            first = ast.unparse(call.args[0]) if call.args else ""
            assert "backend" not in first.lower(), f"{path.relative_to(ROOT)}:{call.lineno}: {ast.unparse(call)}"


def test_nothing_outside_icp_reaches_into_ICP():
    """No module, test or script outside ``registration/icp`` uses a private member of ``ICP``."""
    offenders = []
    for base in (PKG, ROOT / "tests", ROOT / "scripts"):
        for path in base.rglob("*.py"):
            if path.is_relative_to(PKG / "icp") or path == Path(__file__):
                continue
            tree = ast.parse(path.read_text())
            for node in ast.walk(tree):
                if (isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__")
                        and isinstance(node.value, ast.Name) and node.value.id in ("icp", "ICP", "self")
                        and "ICP" in path.read_text()):
                    if node.value.id == "self" and not _inside_icp_subclass(tree, node):
                        continue
                    offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}: {ast.unparse(node)}")
    assert not offenders, offenders


def _inside_icp_subclass(tree: ast.AST, target: ast.AST) -> bool:
    for cls in ast.walk(tree):
        if isinstance(cls, ast.ClassDef) and any(ast.unparse(b).endswith("ICP") for b in cls.bases):
            if any(n is target for n in ast.walk(cls)):
                own = {f.name for f in cls.body if isinstance(f, ast.FunctionDef)}
                return target.attr not in own and target.attr not in ("_tick", "_backend")
    return False


def test_backends_import_nothing_from_the_driver():
    for path in (PKG / "backends").glob("*.py"):
        files = {_module_name(f) for f in PKG.rglob("*.py")}
        assert "registration.icp.loop" not in _imports(path, files), path.name


# ----------------------------------------------------------------------------- registries
@pytest.mark.parametrize("kind", list(REGISTRIES))
def test_registry_entries_describe_themselves(kind):
    reg = REGISTRIES[kind]
    names = reg.names()
    assert names and len(set(names)) == len(names)
    for e in reg.entries():
        assert isinstance(e.name, str) and e.name and isinstance(e.description, str) and e.description, e
        assert isinstance(e.order, int)
    with pytest.raises(RegistrationError, match=f"unknown {kind} 'nope'; choose one of {names[0]}"):
        reg.get("nope")
    assert ["x"] not in reg  # unhashable: not a name, not an exception


@pytest.mark.parametrize("package", ["registration.weighting.kernels", "registration.backends"])
def test_each_module_registers_its_own_entry(package):
    """One module per kernel and per backend, each registering itself (found by discovery, no list)."""
    reg, marker = (KERNELS, "KERNELS.register(") if package.endswith("kernels") else (BACKENDS, "BACKENDS.register(")
    pkg_dir = PKG.joinpath(*package.split(".")[1:])
    mods = sorted(p.stem for p in pkg_dir.glob("*.py") if not p.stem.startswith("_") and marker in p.read_text())
    assert all(pkg_dir.joinpath(f"{m}.py").read_text().count(marker) == 1 for m in mods)
    owners = sorted({type(e).__module__.rpartition(".")[2] for e in reg.entries()} if reg is BACKENDS
                    else {e.weight.__module__.rpartition(".")[2] for e in reg.entries() if e.weight is not None}
                    | {"none"})
    assert owners == mods


def test_schema_allowed_values_are_the_registries():
    from registration import resolve_config

    for key, reg in (("variant", VARIANTS), ("kernel", KERNELS), ("backend", BACKENDS)):
        with pytest.raises(RegistrationError) as info:
            resolve_config(**{key: "nope"})
        msg = str(info.value)
        assert all(f"'{name}'" in msg for name in reg.names()), msg


def test_variants_command_lists_every_registered_entry():
    from typer.testing import CliRunner

    from registration.cli import app

    out = CliRunner().invoke(app, ["variants"]).output
    for reg in (VARIANTS, KERNELS, BACKENDS):
        for name in reg.names():
            assert f"  {name}" in out, name


def test_discovery_finds_every_module_of_a_package(tmp_path, monkeypatch):
    """What adding an entry takes: one module in the package; no list to edit anywhere."""
    pkg = tmp_path / "plugins_demo"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(textwrap.dedent('''
        from dataclasses import dataclass
        from registration.registry import Registry

        @dataclass(frozen=True)
        class Entry:
            name: str
            description: str
            order: int = 100

        ENTRIES = Registry("demo entry", discover=__name__)
    '''))
    for name, order in (("beta", 2), ("alpha", 1)):
        (pkg / f"{name}.py").write_text(
            f"from . import ENTRIES, Entry\nENTRIES.register(Entry({name!r}, 'a {name}', {order}))\n")
    (pkg / "_helpers.py").write_text("raise RuntimeError('underscore modules are not discovered')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    mod = importlib.import_module("plugins_demo")
    assert mod.ENTRIES.names() == ("alpha", "beta") and "beta" in mod.ENTRIES
    with pytest.raises(ValueError, match="registered twice"):
        mod.ENTRIES.register(mod.Entry("alpha", "again"))


def test_registry_without_discovery():
    reg: Registry = Registry("thing")
    assert reg.names() == () and len(reg) == 0


def test_the_public_face():
    for name in registration.__all__:
        assert hasattr(registration, name), name
    assert registration.io.load_cloud is not None
