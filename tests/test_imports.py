"""The services stand alone: no module under `services/` or `schemas/` imports the simulator (`sim`).

A camera host or a robot computer installs and runs its services without the simulator; evaluations,
benchmarks and synthetic data that need it live under `sim/`. The check reads every module with `ast`, so an
import inside a function counts as much as one at the top. A module path held in a string (the CLI's table
of `intercept eval` / `bench` parts, loaded with importlib when that command runs) and a file path such as
`sim/worlds/paper.map.yaml` are not imports.
"""

from __future__ import annotations

import ast
from pathlib import Path

from tests.support import REPO

STANDALONE_PACKAGES = ("services", "schemas")
SIMULATOR = "sim"


def _package_of(path: Path, root: Path) -> list[str]:
    """The dotted package a module file belongs to, as parts (`services/a/b.py` -> services, a)."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    return parts[:-1]  # a package's `__init__` and its modules alike belong to the folder's package


def imported_modules(source: str, package: list[str]) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import statement in `source`, at any depth, in line order.

    `from a.b import c` names `a.b` (a from-import of the simulator names `sim` or below); a relative import
    is resolved against `package`, the importing module's package parts."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            found.append((node.lineno, ".".join([*base, *([node.module] if node.module else [])])))
    return sorted(found)


def _is_simulator(module: str) -> bool:
    return module == SIMULATOR or module.startswith(SIMULATOR + ".")


def simulator_imports(root: Path, packages: tuple[str, ...]) -> list[str]:
    """`path:line: module` for every import of the simulator in the module files of `packages`."""
    offenders = []
    for name in packages:
        for path in sorted((root / name).rglob("*.py")):
            package = _package_of(path, root)
            for lineno, module in imported_modules(path.read_text(encoding="utf-8"), package):
                if _is_simulator(module):
                    offenders.append(f"{path.relative_to(root)}:{lineno}: imports {module}")
    return offenders


def test_no_service_module_imports_the_simulator() -> None:
    offenders = simulator_imports(REPO, STANDALONE_PACKAGES)
    assert not offenders, "modules that must run without the simulator import it:\n" + "\n".join(offenders)


def test_the_check_sees_imports_anywhere_and_nothing_else(tmp_path: Path) -> None:
    pkg = tmp_path / "services" / "part"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "mod.py").write_text(
        "import simplejson, simulation\n"  # names that only start with "sim"
        "from services.simple import x\n"
        "MAP = 'sim/worlds/paper.map.yaml'\n"
        "PART = 'sim.evaluation.mission'\n"
        "def f():\n"
        "    import sim.world\n"
        "    from sim import camera\n"
        "    from sim.world import load_world\n"
        "import sim\n"
    )
    (pkg / "rel.py").write_text("from . import mod\nfrom .. import part\n")
    assert simulator_imports(tmp_path, ("services",)) == [
        "services/part/mod.py:6: imports sim.world",
        "services/part/mod.py:7: imports sim",
        "services/part/mod.py:8: imports sim.world",
        "services/part/mod.py:9: imports sim",
    ]
    assert imported_modules("from . import mod\nfrom ..part import x\n", ["services", "part"]) == [
        (1, "services.part"),
        (2, "services.part"),
    ]
