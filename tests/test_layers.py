"""The layers of docs/ARCHITECTURE.md, checked on the import statements of every module.

This file holds the contract, once. Layers are listed top to bottom; a module may import its
own package, any package of a lower layer, and nothing of its own layer's other packages
(siblings are independent) or of a higher layer. Every import counts, also one inside a
function or under ``TYPE_CHECKING``. Every module must belong to some layer.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ROOTS = ("api", "server", "worker", "client")

#: Top to bottom. The entry points (CLI and demo; HTTP server, queue worker), the HTTP client,
#: the capture driver, the job infrastructure, the vision library, the wire models.
LAYERS: list[list[str]] = [
    ["worker.cli"],
    ["server", "worker.queue", "client"],
    ["worker.capture"],
    ["worker.jobs"],
    ["worker.vision"],
    ["api"],
]

#: Inside the vision library, top to bottom.
VISION_LAYERS: list[list[str]] = [
    ["worker.vision.initialisation"],
    ["worker.vision.tracking"],
    ["worker.vision.export"],
    ["worker.vision.synth", "worker.vision.segmentation"],
    ["worker.vision.foreground", "worker.vision.render"],
    ["worker.vision.learned"],
    ["worker.vision.body", "worker.vision.bundle"],
    ["worker.vision.calibration"],
    [
        "worker.vision.cameras",
        "worker.vision.files",
        "worker.vision.npz_io",
        "worker.vision.child_processes",
    ],
]

#: Packages that may import only these of ours (beyond themselves).
ONLY: dict[str, set[str]] = {"client": {"api"}, "api": set()}

#: Third-party modules a package must not import: the library runs without Redis or HTTP.
NO_THIRD_PARTY: dict[str, set[str]] = {
    "worker.vision": {"redis", "rq", "fastapi", "starlette", "uvicorn", "httpx"},
    "api": {"redis", "rq", "fastapi", "starlette", "uvicorn", "httpx", "numpy", "cv2"},
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports_of(module: str, text: str, is_package: bool = False) -> list[tuple[int, str]]:
    """(line, imported module) of every import in the source ``text`` of ``module``, relative
    imports resolved."""
    package = module.split(".") if is_package else module.split(".")[:-1]
    found = []
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.append((node.lineno, target))
            # "from pkg import sub" may name a submodule
            found += [(node.lineno, f"{target}.{alias.name}") for alias in node.names]
    return found


def _within(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def _place(module: str, layers: list[list[str]]) -> tuple[int, str] | None:
    for depth, layer in enumerate(layers):
        for package in layer:
            if _within(module, package):
                return depth, package
    return None


def _is_ours(module: str) -> bool:
    return module.split(".")[0] in ROOTS


def _exists(module: str) -> bool:
    path = REPO / module.replace(".", "/")
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def violations(module: str, text: str, label: str, is_package: bool = False) -> list[str]:
    """Every import in ``text`` (the source of ``module``) that breaks the contract, as
    'label:line: module -> target (why)'."""
    if module == "worker":  # the folder that holds the layers; its __init__ imports nothing
        imported = [target for _, target in imports_of(module, text, True) if _is_ours(target)]
        return [f"{label}: the worker package imports {imported}"] if imported else []
    if _place(module, LAYERS) is None:
        return [f"{label}: {module} belongs to no layer"]
    problems = []
    for line, target in imports_of(module, text, is_package):
        if _is_ours(target) and not _exists(target):
            continue  # "from pkg import name" of a function, not a module
        why = _why(module, target)
        if why:
            problems.append(f"{label}:{line}: {module} -> {target} ({why})")
    return problems


def _why(source: str, target: str) -> str | None:
    """Why ``source`` may not import ``target``, or None when it may."""
    for package, banned in NO_THIRD_PARTY.items():
        if _within(source, package) and target.split(".")[0] in banned:
            return f"{package} runs without {target.split('.')[0]}"
    if not _is_ours(target):
        return None
    for package, allowed in ONLY.items():
        if _within(source, package) and not _within(target, package):
            if not any(_within(target, a) for a in allowed):
                return f"{package} may import only {sorted(allowed) or 'nothing of ours'}"
    for layers in (LAYERS, VISION_LAYERS):
        src, dst = _place(source, layers), _place(target, layers)
        if src is None or dst is None or src[1] == dst[1]:
            continue
        if dst[0] < src[0]:
            return f"{dst[1]} is a layer above {src[1]}"
        if dst[0] == src[0]:
            return f"{src[1]} and {dst[1]} are independent"
    return None


def _sources() -> list[Path]:
    return sorted(p for root in ROOTS for p in (REPO / root).rglob("*.py"))


def test_every_import_follows_the_layers() -> None:
    problems = [
        problem
        for path in _sources()
        for problem in violations(
            _module_name(path),
            path.read_text(),
            str(path.relative_to(REPO)),
            path.name == "__init__.py",
        )
    ]
    assert not problems, "upward or sideways imports:\n" + "\n".join(problems)


def test_every_vision_package_has_a_layer() -> None:
    vision = REPO / "worker" / "vision"
    packages = {
        _module_name(p if p.is_file() else p / "__init__.py")
        for p in vision.iterdir()
        if (p.suffix == ".py" and p.name != "__init__.py") or (p / "__init__.py").is_file()
    }
    placed = {package for layer in VISION_LAYERS for package in layer}
    assert packages == placed, f"unplaced: {packages - placed}, gone: {placed - packages}"


@pytest.mark.parametrize(
    ("source", "target", "expected"),
    [
        ("worker.vision.tracking.tracker", "worker.jobs.store", "above"),
        ("worker.vision.tracking.tracker", "worker.vision.initialisation.auto", "above"),
        ("worker.vision.synth.bvh", "worker.vision.segmentation.mrf", "independent"),
        ("server.app", "worker.queue.tasks", "independent"),
        ("client.client", "worker.vision.bundle", "only"),
        ("worker.vision.bundle", "redis", "without redis"),
        ("worker.capture.driver", "worker.vision.tracking.sequence", None),
        ("worker.cli.main", "client.client", None),
    ],
)
def test_the_contract_catches_an_upward_import(
    source: str, target: str, expected: str | None
) -> None:
    why = _why(source, target)
    assert (why is None) if expected is None else (why is not None and expected in why), why


def test_an_upward_import_in_a_file_fails() -> None:
    # A real library module with one upward import added fails the check.
    text = (REPO / "worker" / "vision" / "cameras.py").read_text()
    assert violations("worker.vision.cameras", text, "cameras.py") == []
    upward = text + "\nfrom worker.jobs.store import JobStore  # noqa\n"
    problems = violations("worker.vision.cameras", upward, "cameras.py")
    assert len(problems) == 1 and "worker.jobs is a layer above worker.vision" in problems[0]
