"""The package's layers import one way (docs/api.md, CONTRIBUTING.md "Where things live"):

    jaxacc.physics -> jaxacc.solve -> jaxacc.io -> jaxacc.studies -> jaxacc.monitor
        -> fitting -> jaxacc.apps

A module may import its own layer and the layers before it; `jaxacc.errors` and `jaxacc.setup`
are below every layer. Read from the import statements of every module (the import graph, with
relative imports resolved and imports inside functions included), not by grep.
"""

import ast
from pathlib import Path

from helpers import ROOT

LAYERS = [
    ("jaxacc.errors", "jaxacc.setup"),
    ("jaxacc.physics",),
    ("jaxacc.solve",),
    ("jaxacc.io",),
    ("jaxacc.studies",),
    ("jaxacc.monitor",),
    ("fitting",),
    ("jaxacc.apps",),
]


def _layer(module):
    for rank, prefixes in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return rank
    return None


def _module_name(path):
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph():
    """`{module: {imported project module, ...}}` over jaxacc/ and fitting/."""
    graph = {}
    for top in ("jaxacc", "fitting"):
        for path in sorted((ROOT / top).rglob("*.py")):
            name = _module_name(path)
            package = name if path.name == "__init__.py" else name.rpartition(".")[0]
            found = set()
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Import):
                    found.update(a.name for a in node.names)
                elif isinstance(node, ast.ImportFrom):
                    if node.level:
                        base = package.split(".")[: len(package.split(".")) - node.level + 1]
                        mod = ".".join(base + ([node.module] if node.module else []))
                    else:
                        mod = node.module
                    found.add(mod)
                    found.update(f"{mod}.{a.name}" for a in node.names)  # from pkg import module
            graph[name] = {m for m in found if m.split(".")[0] in ("jaxacc", "fitting")}
    return graph


def test_every_module_has_a_layer():
    graph = import_graph()
    unplaced = [m for m in graph if m not in ("jaxacc", "fitting") and _layer(m) is None]
    assert not unplaced, f"modules outside every layer: {unplaced}"


def violations(graph):
    """`["a imports b", ...]` for every import of a later layer."""
    wrong = []
    for module, imports in graph.items():
        rank = _layer(module)
        for imported in imports:
            other = _layer(imported)
            if rank is not None and other is not None and other > rank:
                wrong.append(f"{module} imports {imported}")
    return sorted(wrong)


def test_imports_run_one_way():
    graph = import_graph()
    assert "jaxacc.physics.gas" in graph and "jaxacc.apps.cli" in graph  # the walk found them
    wrong = violations(graph)
    assert not wrong, "imports against the layers:\n" + "\n".join(wrong)


def test_only_the_applications_import_fitting():
    graph = import_graph()
    importers = {m for m, imports in graph.items() if any(i.startswith("fitting") for i in imports)}
    outside = {m for m in importers if not m.startswith(("fitting", "jaxacc.apps"))}
    assert not outside, f"import fitting outside jaxacc.apps: {sorted(outside)}"


def test_the_rule_catches_a_violation(tmp_path, monkeypatch):
    """The check itself can fail: a physics module importing the solver, relatively and inside a
    function, is reported."""
    import test_layers

    (tmp_path / "jaxacc" / "physics").mkdir(parents=True)
    (tmp_path / "fitting").mkdir()
    (tmp_path / "jaxacc" / "physics" / "bad.py").write_text(
        "def f():\n    from ..solve.solver import simulate\n"
    )
    monkeypatch.setattr(test_layers, "ROOT", Path(tmp_path))
    assert violations(import_graph()) == [
        "jaxacc.physics.bad imports jaxacc.solve.solver",
        "jaxacc.physics.bad imports jaxacc.solve.solver.simulate",
    ]


def test_all_lists_every_public_name():
    """`jaxacc.__all__` is a literal list (static analysers read it): it names exactly the lazy
    public names and the set-up functions, and each resolves."""
    import jaxacc

    setup_names = {"configure_process", "enable_compilation_cache", "enable_float64"}
    assert set(jaxacc.__all__) == set(jaxacc._PUBLIC) | setup_names
    assert len(jaxacc.__all__) == len(set(jaxacc.__all__))
    for name in jaxacc.__all__:
        assert getattr(jaxacc, name) is not None, name
