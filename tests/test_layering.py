"""The import graph keeps the documented layering (docs/architecture.md).

Read from the source (every ``import`` statement but those under ``if TYPE_CHECKING``,
function-local ones included, since they run too): a package imports only the packages
below it (geometry < perception < grasping < envs < flowgrasp), the one upward arrow
being the ``envs/run_pick.py`` entry; perception, grasping and geometry never import
PyBullet; no module imports itself through others (no cycle); the
rest of flowgrasp reads of its evaluation wing only the truth, the fingerprints and the
worker pools; and
each command's module is named as the command is.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ORDER = ("geometry", "perception", "grasping", "envs", "flowgrasp")
"""Bottom to top: a package may import those before it."""
ENTRY_POINTS = {"envs.run_pick"}
"""Scripts above every package (``python envs/run_pick.py`` runs the pick command)."""

EVAL_WING = "flowgrasp.eval"
EVAL_SHARED = {
    "flowgrasp.eval",
    "flowgrasp.eval.truth",
    "flowgrasp.eval.fingerprint",
    "flowgrasp.eval.workers",
    "flowgrasp.eval.ray_pool",
}
"""What the rest of flowgrasp may import of the evaluation wing: the truth the pipeline's
records, its explicit oracles and the UI's pose errors read, the checkpoint hash that
``make ship`` checks, and the pools that ``datagen`` renders its shards in (the wing's
own ``__init__`` holds nothing)."""
MISNAMED_COMMANDS: dict[str, str] = {}
"""Commands whose module is not named as the command is: none."""


def _modules() -> dict[str, Path]:
    out = {}
    for package in ORDER:
        for path in (ROOT / package).rglob("*.py"):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def _imports(path: Path, modules: frozenset[str] = frozenset()) -> set[str]:
    """Every absolute name ``path`` imports at run time: ``from m import n`` is an import of
    the module ``m.n`` when ``m.n`` is one of ``modules`` (a package's submodule: the
    package's ``__init__`` runs first but is not what is imported), else of ``m`` and
    ``m.n``."""
    tree = ast.parse(path.read_text())
    typing_only = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            typing_only.update(id(sub) for sub in ast.walk(node))
    names = set()
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            full = {f"{node.module}.{alias.name}" for alias in node.names}
            names.update(full)
            if not full <= modules:
                names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
    return names


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    known = frozenset(modules)
    return {
        m: {n for n in _imports(p, known) if n in modules and n != m} for m, p in modules.items()
    }


def test_packages_import_only_what_lies_below_them():
    upward = []
    for module, targets in _graph().items():
        level = ORDER.index(module.split(".")[0])
        for target in targets:
            if ORDER.index(target.split(".")[0]) > level and module not in ENTRY_POINTS:
                upward.append(f"{module} -> {target}")
    assert not upward, "imports against the layering: " + ", ".join(sorted(upward))


def test_perception_grasping_and_geometry_never_import_pybullet():
    modules = _modules()
    found = [
        m
        for m, path in modules.items()
        if m.split(".")[0] in ("geometry", "perception", "grasping")
        and any(n.split(".")[0] == "pybullet" for n in _imports(path))
    ]
    assert not found, f"PyBullet imported by {found}"


def test_no_import_cycle():
    cycles = _strongly_connected(_graph())
    assert not cycles, "import cycles: " + "; ".join(str(sorted(c)) for c in cycles)
    # The check itself finds a cycle when one is there.
    assert _strongly_connected({"a": {"b"}, "b": {"a"}, "c": {"a"}}) == [{"a", "b"}]


def test_a_submodule_imported_from_its_package_is_an_import_of_the_submodule(tmp_path):
    source = tmp_path / "m.py"
    source.write_text("from p import sub, name\nfrom p import sub\nimport q.r\n")
    # 'name' is no module: the package itself is imported for it (its __init__ holds it).
    assert _imports(source, frozenset({"p", "p.sub"})) == {"p", "p.sub", "p.name", "q.r"}
    source.write_text("from p import sub\n")
    assert _imports(source, frozenset({"p", "p.sub"})) == {"p.sub"}


def _in_wing(module: str) -> bool:
    return module == EVAL_WING or module.startswith(EVAL_WING + ".")


def test_the_rest_of_flowgrasp_reads_of_the_eval_wing_only_its_truth_and_fingerprints():
    graph = _graph()
    found = sorted(
        f"{module} -> {target}"
        for module, targets in graph.items()
        if module.startswith("flowgrasp") and not _in_wing(module)
        for target in targets
        if _in_wing(target) and target not in EVAL_SHARED
    )
    assert not found, "the eval wing imported from outside it: " + ", ".join(found)
    # What the rest imports of the wing imports nothing else of flowgrasp back: no cycle.
    for shared in EVAL_SHARED:
        back = {t for t in graph[shared] if t.startswith("flowgrasp") and t not in EVAL_SHARED}
        assert not back, f"{shared} imports {sorted(back)}"


def test_every_commands_module_is_named_as_the_command_is():
    from flowgrasp.cli import SUBCOMMANDS

    modules = _modules()
    misnamed = {}
    for command, (module, _, _) in SUBCOMMANDS.items():
        assert module in modules, f"{command}: no module {module}"
        if module.rsplit(".", 1)[-1] != command.replace("-", "_"):
            misnamed[command] = module
    assert misnamed == MISNAMED_COMMANDS, misnamed


def _strongly_connected(graph: dict[str, set[str]]) -> list[set[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out = []
    counter = 0
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph.get(root, ()))))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component = set()
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.add(member)
                    if member == node:
                        break
                if len(component) > 1:
                    out.append(component)
    return out


def test_the_architecture_document_names_every_package_in_its_layer_order():
    text = (ROOT / "docs" / "architecture.md").read_text()
    block = text.split("## Packages and who imports whom", 1)[1].split("```")[1]
    shown = [line.split("/")[0] for line in block.splitlines() if line[:1].isalpha()]
    assert shown == list(reversed(ORDER)), shown


def test_the_architecture_documents_subcommand_table_is_the_clis():
    from flowgrasp.cli import SUBCOMMANDS

    text = (ROOT / "docs" / "architecture.md").read_text()
    table = text.split("| subcommand | module | function |", 1)[1].split("\n\n", 1)[0]
    shown = {}
    for line in table.strip().splitlines()[1:]:
        command, module, function = (c.strip() for c in line.strip().strip("|").split("|"))
        shown[command.strip("`")] = (module.strip("`"), function.split("`")[1])
    assert shown == {c: (m, cfg) for c, (m, cfg, _) in SUBCOMMANDS.items()}


def test_the_architecture_document_names_what_each_package_imports_of_the_others():
    import re

    text = (ROOT / "docs" / "architecture.md").read_text()
    block = text.split("## Packages and who imports whom", 1)[1].split("```")[1]
    named: dict[str, set[str]] = {}
    package = None
    for line in block.splitlines():
        if line[:1].isalpha():
            package = line.split("/")[0]
            named[package] = set()
        if package is not None and "imports:" in block and package != "flowgrasp":
            named[package] |= set(
                re.findall(r"\b(?:geometry|perception|grasping|envs)\.\w+(?:\.\w+)*", line)
            )
    graph = _graph()
    for package in ("envs", "grasping", "perception", "geometry"):
        actual = {
            target
            for module, targets in graph.items()
            if module.split(".")[0] == package
            for target in targets
            if target.split(".")[0] not in (package, "flowgrasp")
        }
        assert named[package] == actual, (package, sorted(named[package]), sorted(actual))
