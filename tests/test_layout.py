"""The folders are the architecture: what a bundle carries imports nothing but numpy, onnxruntime and the
standard library, and no folder reaches into another's private names."""

import ast
import sys
from pathlib import Path

import recsm
import recsm_export

PACKAGES = [Path(recsm.__file__).parent, Path(recsm_export.__file__).parent]
RUNTIME = Path(recsm_export.__file__).parent / "runtime"
# Inside a bundle the runtime's modules sit side by side under these names (export/bundle.py copies them).
BUNDLE_NAMES = {"runner"} | {f"recsm_{name}" for name in ("manifest", "providers", "openvino_backend", "depth", "graph_sessions",
                                                          "session_choice", "frame_geometry", "frames", "keyframe_policy",
                                                          "photometric", "stats", "runner_options", "left_right", "sessions", "ort_backend")}


def imports(path: Path):
    """(module imported, names taken from it, the statement's level) for every import in the file."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, [], 0
        elif isinstance(node, ast.ImportFrom):
            yield node.module or "", [a.name for a in node.names], node.level


def module_name(path: Path) -> str:
    root = next(p for p in PACKAGES if p in path.parents)
    parts = path.relative_to(root.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def resolve(path: Path, module: str, level: int) -> str:
    if not level:
        return module
    package = module_name(path).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    base = package[: len(package) - (level - 1)]
    return ".".join(base + ([module] if module else []))


def test_the_runtime_imports_only_numpy_onnxruntime_and_the_standard_library():
    allowed = set(sys.stdlib_module_names) | {"numpy", "onnxruntime", "__future__"} | BUNDLE_NAMES
    files = sorted(RUNTIME.glob("*.py"))
    assert {f.name for f in files} >= {"runner.py", "manifest.py", "providers.py", "depth.py"}
    for path in files:
        for module, _, level in imports(path):
            if level:  # within the runtime package
                assert resolve(path, module, level).startswith("recsm_export.runtime"), f"{path.name}: from {'.' * level}{module}"
                continue
            assert module.split(".")[0] in allowed, f"{path.name} imports {module}: a bundle carries this file without it"


def test_no_module_imports_a_private_name_of_another_folder():
    offences = []
    for root in PACKAGES:
        for path in root.rglob("*.py"):
            own_folder = module_name(path).rsplit(".", 0 if path.name == "__init__.py" else 1)[0]
            for module, names, level in imports(path):
                target = resolve(path, module, level)
                if not target.startswith(("recsm.", "recsm_export.")) and target not in ("recsm", "recsm_export"):
                    continue
                target_folder = target if (Path(root.parent, *target.split(".")) / "__init__.py").exists() else target.rsplit(".", 1)[0]
                private = [n for n in names if n.startswith("_") and n != "__future__"]
                if private and target_folder != own_folder:
                    offences.append(f"{module_name(path)}: from {target} import {', '.join(private)}")
    assert offences == []
