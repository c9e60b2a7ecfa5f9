"""Layers read one way (issue #14): every import of every module, at the top or inside a
function, points to its own layer or one below. A new module must be placed in LAYERS."""

import ast
from pathlib import Path

import soundmap

ROOT = Path(soundmap.__file__).parent

# Lowest first. A module belongs to the layer of its longest matching prefix.
LAYERS: list[tuple[str, tuple[str, ...]]] = [
    # The bound C++ stages, thin wrappers, the config schema, readers and value types (the
    # occupancy grid is one: io reads it from bags, robot and outputs use it), scoring, and
    # where independent jobs run (executors: any layer may hand work to a pool).
    ("core", ("soundmap", "soundmap._core", "soundmap._robot", "soundmap.config",
              "soundmap.errors", "soundmap.limits", "soundmap.progress", "soundmap.data",
              "soundmap.io", "soundmap.executors",
              "soundmap.frontend", "soundmap.health", "soundmap.mapping", "soundmap.results",
              "soundmap.evaluate", "soundmap.robot.maps")),
    # Stage drivers that need no chain: the simulator, localization and planning.
    ("sim/robot", ("soundmap.sim", "soundmap.robot")),
    # Identification: the model file, training from given frames, calibration, evaluation.
    ("identify", ("soundmap.pcms", "soundmap.classify")),
    # Datasets and recipes: the sound library, its frozen benchmark, room training, the mapping
    # test scenes.
    ("datasets", ("soundmap.library", "soundmap.benchmark", "soundmap.room_training",
                  "soundmap.mapping_scenes", "soundmap.protocols")),
    # The chain and its drivers: pose providers + pipeline + run record + output files.
    ("chain", ("soundmap.pipeline", "soundmap.runner", "soundmap.bag_run", "soundmap.live",
               "soundmap.outputs", "soundmap.viz", "soundmap.view", "soundmap.explore")),
    # Commands: parse, validate, call.
    ("commands", ("soundmap.commands", "soundmap.cli", "soundmap.__main__", "soundmap.batch")),
]


def layer_of(module: str) -> int | None:
    best, level = -1, None
    for i, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and len(p) > best:
                best, level = len(p), i
    return level


def modules() -> dict[str, Path]:
    out = {}
    for f in ROOT.rglob("*.py"):
        parts = f.relative_to(ROOT).with_suffix("").parts
        name = ".".join(("soundmap", *parts)).removesuffix(".__init__")
        out[name] = f
    return out


def imports(path: Path, module: str) -> set[str]:
    out = set()
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "soundmap"}
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against the package
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                name = f"{base}.{node.module}" if node.module else base
            else:
                name = node.module or ""
            if name.split(".")[0] == "soundmap":
                out.add(name)
                # `from soundmap import room_training` imports the module soundmap.room_training
                out |= {f"{name}.{a.name}" for a in node.names
                        if f"{name}.{a.name}" in _MODULES}
    return out


_MODULES = set(modules())


def test_every_module_has_a_layer():
    missing = sorted(m for m in modules() if layer_of(m) is None)
    assert not missing, f"place these modules in a layer of tests/python/test_layers.py: {missing}"


def test_no_module_imports_a_layer_above_it():
    wrong = []
    for mod, path in sorted(modules().items()):
        here = layer_of(mod)
        for target in sorted(imports(path, mod)):
            there = layer_of(target)
            if here is not None and there is not None and there > here:
                wrong.append(f"{mod} ({LAYERS[here][0]}) -> {target} ({LAYERS[there][0]})")
    assert not wrong, "upward imports:\n" + "\n".join(wrong)


def test_the_check_sees_an_upward_import(tmp_path):
    """The control: an import of the chain from a core module is caught."""
    f = tmp_path / "probe.py"
    f.write_text("def f():\n    from soundmap.pipeline import Pipeline\n")
    found = imports(f, "soundmap.io.probe")
    assert "soundmap.pipeline" in found
    assert layer_of("soundmap.pipeline") > layer_of("soundmap.io.probe")
    # ... also when the module is named in the import list.
    f.write_text("def f():\n    from soundmap import room_training\n")
    assert "soundmap.room_training" in imports(f, "soundmap.pcms")
