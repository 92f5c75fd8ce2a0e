"""The package's import graph: no cycles, no hidden (function-level) imports between dogbo modules,
no private names used across modules, and each layer free of what it must not know."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "dogbo"


def module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


MODULES = {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def resolve(name: str) -> str | None:
    """The dogbo module an imported name lives in (``dogbo.sim.gait`` for ``dogbo.sim.gait.X``)."""
    while name:
        if name in MODULES:
            return name
        name = name.rpartition(".")[0]
    return None


def imports(path: Path) -> list[tuple[str, str, bool, int]]:
    """``(imported dogbo module, imported name or '', at module level?, line)`` of a source file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    top = {id(n) for n in tree.body}
    for node in tree.body:  # `if TYPE_CHECKING:` blocks count as module level
        if isinstance(node, ast.If):
            top |= {id(n) for n in node.body}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("dogbo"):
                    out.append((a.name, "", id(node) in top, node.lineno))
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0 and node.module.startswith("dogbo"):
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                target = sub if sub in MODULES else node.module
                out.append((target, "" if sub in MODULES else a.name, id(node) in top, node.lineno))
    return out


def graph() -> dict[str, set[str]]:
    g: dict[str, set[str]] = {m: set() for m in MODULES}
    for mod, path in MODULES.items():
        for target, _, _, _ in imports(path):
            t = resolve(target)
            if t is not None and t != mod:
                g[mod].add(t)
    return g


def test_no_function_level_imports_between_dogbo_modules():
    hidden = [
        f"{module_name(p)}:{line} imports {t}"
        for p in MODULES.values()
        for t, _, at_top, line in imports(p)
        if not at_top
    ]
    assert not hidden, "imports hidden in functions (they hide import cycles):\n" + "\n".join(hidden)


def test_no_private_names_across_modules():
    private = [
        f"{module_name(p)}:{line} uses {t}.{name}"
        for p in MODULES.values()
        for t, name, _, line in imports(p)
        if name.startswith("_") and resolve(t) != module_name(p)
    ]
    private += [
        f"{module_name(p)} imports private module {t}"
        for p in MODULES.values()
        for t, _, _, _ in imports(p)
        if any(part.startswith("_") and part != "__init__" for part in t.split("."))
        and t.rpartition(".")[0] != module_name(p).rpartition(".")[0]
    ]
    assert not private, "\n".join(private)


def find_cycle(g: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in sorted(g[m]):
            if state.get(n) == 1:
                return stack[stack.index(n) :] + [n]
            if n not in state and (c := visit(n)):
                return c
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(g):
        if m not in state and (c := visit(m)):
            return c
    return None


def test_the_import_graph_has_no_cycle():
    g = graph()
    # a package imports its own submodules by design (re-exports): those edges are not layering
    for m in g:
        if MODULES[m].name == "__init__.py":
            g[m] = {t for t in g[m] if not t.startswith(m + ".")}
    cycle = find_cycle(g)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_find_cycle_finds_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


# what each layer must not import, directly or through another dogbo module
FORBIDDEN = {
    "dogbo.gp": ("mujoco", "hydra", "dogbo.sim", "dogbo.maps", "dogbo.bo", "dogbo.diagnose", "dogbo.apps"),
    "dogbo.bo": ("mujoco", "hydra", "dogbo.sim", "dogbo.maps", "dogbo.diagnose", "dogbo.apps"),
    "dogbo.sim": ("torch", "gpytorch", "botorch", "hydra", "dogbo.gp", "dogbo.bo", "dogbo.maps", "dogbo.apps"),
    "dogbo.maps": ("torch", "gpytorch", "botorch", "hydra", "dogbo.gp", "dogbo.bo", "dogbo.apps"),
    "dogbo.diagnose": ("torch", "gpytorch", "botorch", "hydra", "dogbo.gp", "dogbo.bo", "dogbo.maps", "dogbo.apps"),
}


@pytest.mark.parametrize("layer", sorted(FORBIDDEN))
def test_layer_does_not_load_what_it_must_not_know(layer):
    mods = sorted(m for m in MODULES if m == layer or m.startswith(layer + "."))
    code = "import sys\n" + "".join(f"import {m}\n" for m in mods) + "print('\\n'.join(sorted(sys.modules)))"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    loaded = res.stdout.split()
    bad = sorted({f for f in FORBIDDEN[layer] for m in loaded if m == f or m.startswith(f + ".")})
    assert not bad, f"importing {layer} loads {', '.join(bad)}"


def test_the_public_api_is_the_kernels_without_the_simulator():
    code = (
        "import sys; from dogbo import DoGKernel, AdjustedDoGKernel, FeatureTable, as_feature_map; "
        "print(int('mujoco' in sys.modules))"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0 and res.stdout.strip() == "0", res.stderr[-2000:]
