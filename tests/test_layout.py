"""The house rules, read from the code's own imports (docs/architecture.md, "Dependency direction").

base (infotrack) <- camera <- flightsim, base <- camera <- companion; flightsim never imports
companion; companion imports flightsim only inside the experiment commands; tracking and planning
do no I/O; no import circle; no module takes another module's private names; no file over 600
lines.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("infotrack", "camera", "flightsim", "companion")
MAX_LINES = 600
# modules that mean I/O (sockets, processes, threads, files, MAVLink, video), kept out of the
# pure estimation and planning code
IO_MODULES = (
    "socket",
    "subprocess",
    "threading",
    "multiprocessing",
    "asyncio",
    "queue",
    "pymavlink",
    "cv2",
    "jsbsim",
    "infotrack.runlog",
    "infotrack.frame_wire",
    "infotrack.mavlink",
    "infotrack.bundled",
)


@dataclass(frozen=True)
class Import:
    module: str  # the importing module
    target: str  # the module imported (``from a.b import c`` gives a.b, or a.b.c if a module)
    names: tuple[str, ...]  # names taken with ``from ... import``
    lazy: bool  # inside a function (imported only when it runs)
    line: int


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def source_files() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))


def _resolve(module: str, node: ast.ImportFrom, is_package: bool) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".")
    base = base if is_package else base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join([*base, *([node.module] if node.module else [])])


def read_imports(path: Path, known: set[str]) -> list[Import]:
    module = module_name(path)
    tree = ast.parse(path.read_text(), str(path))
    out: list[Import] = []

    def visit(node: ast.AST, lazy: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inner = lazy or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
            if isinstance(child, ast.Import):
                for alias in child.names:
                    out.append(Import(module, alias.name, (), lazy, child.lineno))
            elif isinstance(child, ast.ImportFrom):
                target = _resolve(module, child, path.name == "__init__.py")
                plain = tuple(a.name for a in child.names if f"{target}.{a.name}" not in known)
                for alias in child.names:  # `from pkg import module` imports the module
                    if f"{target}.{alias.name}" in known:
                        out.append(Import(module, f"{target}.{alias.name}", (), lazy, child.lineno))
                if plain:
                    out.append(Import(module, target, plain, lazy, child.lineno))
            visit(child, inner)

    visit(tree, False)
    return out


@pytest.fixture(scope="module")
def imports() -> list[Import]:
    files = source_files()
    known = {module_name(p) for p in files}
    return [imp for p in files for imp in read_imports(p, known)]


def _within(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def _violations(imports: list[Import], importer: str, forbidden: tuple[str, ...]) -> list[str]:
    return [
        f"{i.module}:{i.line} imports {i.target}"
        for i in imports
        if _within(i.module, importer) and any(_within(i.target, f) for f in forbidden)
    ]


def test_the_base_imports_no_package_above_it(imports):
    assert _violations(imports, "infotrack", ("camera", "flightsim", "companion")) == []


def test_camera_imports_only_the_base(imports):
    assert _violations(imports, "camera", ("flightsim", "companion")) == []


def test_camera_holds_no_mavlink_or_config_code(imports):
    assert _violations(imports, "camera", ("pymavlink", "tomllib")) == []
    assert [p.name for p in (ROOT / "camera").glob("*.py") if "mavlink" in p.name] == []


def test_flightsim_never_imports_companion(imports):
    assert _violations(imports, "flightsim", ("companion",)) == []


def test_companion_imports_flightsim_only_lazily_in_the_experiments(imports):
    bad = [
        f"{i.module}:{i.line} imports {i.target}"
        for i in imports
        if _within(i.module, "companion")
        and _within(i.target, "flightsim")
        and not (_within(i.module, "companion.experiments") and i.lazy)
    ]
    assert bad == []


@pytest.mark.parametrize("pure", ["companion.tracking", "companion.planning"])
def test_tracking_and_planning_do_no_io(imports, pure):
    others = ("flightsim", *(f"companion.{p}" for p in ("link", "video", "live", "replay")))
    bad = _violations(imports, pure, (*IO_MODULES, *others, "companion.experiments"))
    bad += _violations(imports, pure, ("companion.pipeline",))
    assert bad == []


def test_tracking_does_not_import_planning(imports):
    assert _violations(imports, "companion.tracking", ("companion.planning",)) == []


def test_no_module_takes_another_modules_private_names(imports):
    bad = [
        f"{i.module}:{i.line} takes {name} from {i.target}"
        for i in imports
        for name in i.names
        if name.startswith("_")
        and not name.startswith("__")
        and i.target != i.module
        and i.target.split(".")[0] in PACKAGES
    ]
    assert bad == []


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def strong(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            strong(v)
    return out


def test_no_import_circle(imports):
    known = {i.module for i in imports}
    edges: dict[str, set[str]] = {}
    for i in imports:
        target = i.target
        while target and target not in known:  # `import a.b.c` names a name inside a.b
            target = target.rpartition(".")[0]
        if target and target != i.module and not _within(i.module, target):
            edges.setdefault(i.module, set()).add(target)
    assert _cycles(edges) == []


def test_the_cycle_finder_sees_a_circle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_the_import_reader_sees_lazy_private_and_module_imports(tmp_path, monkeypatch):
    pkg = tmp_path / "companion" / "experiments"
    pkg.mkdir(parents=True)
    src = pkg / "mod.py"
    src.write_text(
        "from companion.experiments import other\n"
        "from companion.experiments.other import _private\n"
        "def f():\n    import flightsim.sim\n"
    )
    (pkg / "other.py").write_text("")
    monkeypatch.setattr(f"{__name__}.ROOT", tmp_path)
    known = {"companion.experiments.mod", "companion.experiments.other"}
    got = read_imports(src, known)
    assert [(i.target, i.names, i.lazy) for i in got] == [
        ("companion.experiments.other", (), False),
        ("companion.experiments.other", ("_private",), False),
        ("flightsim.sim", (), True),
    ]


def test_files_fit_one_reading():
    long = {
        str(p.relative_to(ROOT)): n
        for p in [*source_files(), *(ROOT / "benchmarks").glob("*.py")]
        if (n := len(p.read_text().splitlines())) > MAX_LINES
    }
    assert long == {}
