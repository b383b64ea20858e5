"""The layers as a contract: who may import whom among schemas, services, agents and the composition layer.

- ``schemas`` imports nothing of ours but ``schemas``.
- The runtime (``RUNTIME``: the bus, the service runtime, settings, config files, errors) imports only
  ``schemas`` and the runtime.
- ``services`` outside ``services.app`` never imports ``agents``.
- ``agents`` imports ``schemas`` and the runtime, nothing else of ``services``.
- ``services.app`` (the composition layer) may import anything; nothing below imports it, except a script's
  entry point (a ``__main__.py`` or an ``if __name__ == "__main__":`` block), which only runs as ``python -m``.
- ``services.testing`` (inputs with known answers) is for the tests and the benchmarks: nothing of the product
  imports it.

Imports are read from the syntax tree: ``import`` and ``from ... import`` anywhere in a module (inside functions
too, relative ones resolved), ``importlib.import_module("...")`` and ``__import__("...")`` with a literal name,
and any string literal that is a dotted name under one of our packages (a command table's module names).
"""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("schemas", "services", "agents")
APP = "services.app"
TESTING = "services.testing"
RUNTIME = ("services.runtime", "services.bus", "services.errors", "services.configfile", "services.settings")
_MODULE_STRING = re.compile(r"(?:schemas|services|agents)(?:\.[A-Za-z_]\w*)+")


@dataclass(frozen=True)
class Import:
    module: str  # the importing module
    target: str  # what it names: a module, or a module and an attribute ("services.bus.Publisher")
    line: int
    entry_point: bool  # in a __main__.py or under ``if __name__ == "__main__":``


def _within(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_main_guard(node: ast.AST) -> bool:
    if not isinstance(node, ast.If) or not isinstance(node.test, ast.Compare):
        return False
    t = node.test
    sides = [t.left, *t.comparators]
    return (
        len(sides) == 2
        and isinstance(t.ops[0], ast.Eq)
        and any(isinstance(s, ast.Name) and s.id == "__name__" for s in sides)
        and any(isinstance(s, ast.Constant) and s.value == "__main__" for s in sides)
    )


def _targets(node: ast.AST, module: str, is_package: bool) -> list[str]:
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    if isinstance(node, ast.ImportFrom):
        base = node.module or ""
        if node.level:
            package = module.split(".") if is_package else module.split(".")[:-1]
            package = package[: len(package) - (node.level - 1)]
            base = ".".join([*package, *([base] if base else [])])
        return [f"{base}.{a.name}" if a.name != "*" else base for a in node.names]
    if isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
        f = node.func
        name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
        if name in ("import_module", "__import__", "find_spec") and isinstance(node.args[0].value, str):
            return [node.args[0].value]
    if isinstance(node, ast.Constant) and isinstance(node.value, str) and _MODULE_STRING.fullmatch(node.value):
        return [node.value]
    return []


_IMPORTING = (ast.Import, ast.ImportFrom, ast.Call, ast.Constant)


def imports_of(path: Path, root: Path) -> list[Import]:
    module = module_name(path, root)
    is_package = path.name == "__init__.py"
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found: list[Import] = []

    stack: list[tuple[ast.AST, bool]] = [(tree, path.name == "__main__.py")]
    while stack:
        node, entry = stack.pop()
        if isinstance(node, _IMPORTING):
            for target in _targets(node, module, is_package):
                if target.split(".")[0] in PACKAGES:
                    found.append(Import(module, target, getattr(node, "lineno", 0), entry))
        entry = entry or _is_main_guard(node)
        stack.extend((child, entry) for child in ast.iter_child_nodes(node))
    return sorted(dict.fromkeys(found), key=lambda i: i.line)  # import_module("x"): a call and its string


def broken_rule(imp: Import) -> str | None:
    """Why this import crosses a layer, or None when it is allowed."""
    src, dst = imp.module, imp.target
    if _within(dst, TESTING) and not _within(src, TESTING):
        return "the product never imports the test inputs"
    if _within(src, APP):
        return None
    if _within(dst, APP) and not imp.entry_point:
        return "nothing below the composition layer imports it"
    if _within(src, "schemas") and not _within(dst, "schemas"):
        return "schemas import nothing of ours but schemas"
    if any(_within(src, r) for r in RUNTIME) and not (_within(dst, "schemas") or any(_within(dst, r) for r in RUNTIME)):
        return "the runtime imports only schemas and the runtime"
    if _within(src, "services") and _within(dst, "agents"):
        return "services never import agents"
    if (
        _within(src, "agents")
        and _within(dst, "services")
        and not any(_within(dst, r) for r in RUNTIME)
        and not (_within(dst, APP) and imp.entry_point)
    ):
        return f"agents use nothing of services but the runtime ({', '.join(RUNTIME)})"
    return None


def violations(root: Path) -> list[str]:
    out = []
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            for imp in imports_of(path, root):
                why = broken_rule(imp)
                if why is not None:
                    rel = path.relative_to(root)
                    out.append(f"{rel}:{imp.line}: {imp.module} -> {imp.target}: {why}")
    return out


def test_the_layers_hold() -> None:
    assert violations(ROOT) == []


def test_the_checker_sees_every_kind_of_import() -> None:
    imps = {i.target for i in imports_of(ROOT / "services" / "app" / "cli.py", ROOT)}
    assert "agents.agent_cli" in imps  # a module name in the command table
    assert any(_within(t, "services.app") for t in imps)


def _tree(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    for package in {Path(rel).parent for rel in files}:
        for d in [package, *package.parents]:
            if str(d) != "." and not (root / d / "__init__.py").exists():
                (root / d / "__init__.py").write_text("")


def test_the_checker_finds_each_violation(tmp_path: Path) -> None:
    _tree(
        tmp_path,
        {
            "schemas/a.py": "from services.bus import Publisher\n",
            "services/b.py": "def f():\n    import agents.reach\n",
            "services/c.py": "import importlib\nmod = importlib.import_module('agents.process')\n",
            "services/d.py": "TABLE = {'agent': ('agents.simulate_cli', 'help text')}\n",
            "services/assignment/e.py": "from ..app import cli\n",
            "services/bus.py": "from services.recorder import Recorder\n",
            "agents/f.py": "from services import recorder\n",
            "agents/g.py": "from services.assignment.solver import solve\n",
            "services/app/h.py": "from services.testing.scans import half_visible_pipe\n",
        },
    )
    found = violations(tmp_path)
    assert [v.split(":")[0] for v in found] == [
        "schemas/a.py",
        "services/app/h.py",
        "services/assignment/e.py",
        "services/b.py",
        "services/bus.py",
        "services/c.py",
        "services/d.py",
        "agents/f.py",
        "agents/g.py",
    ], found
    assert "services.app.cli" in found[2]


def test_the_checker_allows_what_the_layers_allow(tmp_path: Path) -> None:
    _tree(
        tmp_path,
        {
            "schemas/a.py": "from schemas import codec\nfrom . import topics\nimport numpy\n",
            "services/runtime.py": "from services import bus\nfrom schemas.messages import ServiceStatus\n",
            "services/b.py": "from services.runtime import Service\n'''Docs naming agents.reach in prose.'''\n",
            "services/c.py": "if __name__ == '__main__':\n    from services.app.cli import main\n",
            "services/__main__.py": "from services.app.cli import main\n",
            "services/app/cli.py": "import agents.process\nTABLE = {'demo': 'services.app.demo'}\n",
            "agents/d.py": "from services.runtime import Service\nfrom services.settings import BusSettings\n",
            "agents/e.py": "from .d import Service\nfrom schemas import geometry\n",
        },
    )
    assert violations(tmp_path) == []


def test_a_main_block_may_not_import_agents_from_services(tmp_path: Path) -> None:
    _tree(tmp_path, {"services/c.py": "if __name__ == '__main__':\n    import agents.process\n"})
    assert len(violations(tmp_path)) == 1
