"""Typed configs with strict keys: presets state scale, variants state only their difference from full."""

from __future__ import annotations

import pytest
import yaml

from tgm.config import (
    ABLATIONS_DIR,
    PRESETS,
    VARIANTS,
    ConfigError,
    load_config,
    parse_override,
)


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("variant", VARIANTS)
def test_every_preset_and_variant_loads(preset, variant):
    cfg = load_config(preset, variant)
    assert cfg.preset == preset and cfg.variant == variant


@pytest.mark.parametrize("preset", ["standard", "paper"])
def test_the_published_presets_cover_table1_in_its_order_and_the_remedy_tasks(preset):
    from tgm_reports.reference import REMEDY_TASKS
    from tgm.sim.tasks import TABLE1_COLUMNS

    tasks = load_config(preset).demos.tasks
    assert tasks[:18] == list(TABLE1_COLUMNS) and len(TABLE1_COLUMNS) == 18
    assert set(REMEDY_TASKS.values()) | {"setup_chess"} <= set(tasks)


def test_a_typo_is_an_error_listing_the_valid_keys():
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \['stepz'\].*valid keys: .*'steps'"):
        load_config("smoke", "full", ["train.stepz=3"])
    with pytest.raises(ConfigError, match="unknown key"):
        load_config("smoke", "full", ["trian.steps=3"])
    with pytest.raises(ConfigError, match="valid presets"):
        load_config("quik")
    with pytest.raises(ConfigError, match="valid variants"):
        load_config("quick", "ful")


def test_overrides_are_typed():
    cfg = load_config("smoke", "full", ["train.steps=77", "demos.tasks=[stack_cups, push_buttons]"])
    assert cfg.train.steps == 77 and cfg.demos.tasks == ["stack_cups", "push_buttons"]
    with pytest.raises(ConfigError, match="train.steps"):
        load_config("smoke", "full", ["train.steps=many"])
    with pytest.raises(ConfigError, match="section.key=value"):
        parse_override("train.steps")


def test_the_baseline_is_the_conventional_recipe():
    """(That every variant differs from full in exactly its file's keys: tests/test_variants.py.)"""
    b = load_config("quick", "baseline")
    assert b.replay.strategy == "conventional" and not b.replay.clean and b.model.color_stream == "none"
    assert not b.augment.mixup.intra_task and not b.augment.mixup.cross_task


# ------------------------------------------------------------------------------------- every key is read somewhere

# Leaf keys no code outside tgm/config.py reads, each with the reason it is still a key. Keep this list empty
# unless a key is read by a mechanism the scan below cannot see.
UNREAD_KEY_EXCEPTIONS: dict[str, str] = {}


def _leaf_keys(model_cls, prefix: str = "") -> dict[str, type]:
    """Dotted leaf key -> the config class that holds it."""
    from tgm.config import Strict

    out: dict[str, type] = {}
    for name, field in model_cls.model_fields.items():
        ann = field.annotation
        if isinstance(ann, type) and issubclass(ann, Strict):
            out.update(_leaf_keys(ann, f"{prefix}{name}."))
        else:
            out[f"{prefix}{name}"] = model_cls
    return out


def _config_reads(roots) -> tuple[set[tuple[str, str]], set[str], set[tuple[str, str]]]:
    """What the package's code (tgm/config.py excluded) reads of a config, found in its syntax trees:

    * ``(parent, key)`` pairs: an access ``<...>.parent.key``, ``<...>["parent"]["key"]``, or ``x.key`` /
      ``x["key"]`` / ``x.get("key")`` on a name ``x`` that is ``parent`` or was assigned from ``<...>.parent`` or
      ``<...>["parent"]``;
    * bare names: any attribute ``.key`` (but ``self.key``) or string subscript / ``.get`` key;
    * ``(class, key)`` pairs: ``x.key`` on a parameter ``x`` annotated with a config class.
    """
    import ast

    pairs, names, typed = set(), set(), set()

    def key_of(node):
        """The parent name ``node`` denotes: ``<...>.parent`` or ``<...>["parent"]``."""
        if isinstance(node, ast.Attribute):
            return node.attr
        if isinstance(node, ast.Subscript) and isinstance(node.slice, ast.Constant) and isinstance(node.slice.value, str):
            return node.slice.value
        return None

    def scan(scope) -> None:
        """The reads in ``scope`` (a module or a function), its assignments and annotated parameters resolving
        the names it reads through."""
        alias: dict[str, str] = {}
        annotated: dict[str, str] = {}
        for node in ast.walk(scope):
            if isinstance(node, ast.Assign):
                targets, values = node.targets, [node.value]
                if len(targets) == 1 and isinstance(targets[0], ast.Tuple) and isinstance(node.value, ast.Tuple):
                    targets, values = targets[0].elts, node.value.elts
                for t, v in zip(targets, values * (len(targets) if len(values) == 1 else 1)):
                    if isinstance(t, ast.Name) and (k := key_of(v)) is not None:
                        alias[t.id] = k
        if isinstance(scope, (ast.FunctionDef, ast.AsyncFunctionDef)):
            a = scope.args
            for arg in [*a.posonlyargs, *a.args, *a.kwonlyargs]:
                if arg.annotation is not None:
                    annotated[arg.arg] = ast.unparse(arg.annotation).split("|")[0].strip().split(".")[-1]
        for node in ast.walk(scope):
            if isinstance(node, (ast.Attribute, ast.Subscript)):
                k, obj = key_of(node), node.value
            elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "get"
                  and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
                k, obj = node.args[0].value, node.func.value
            else:
                continue
            if k is None:
                continue
            if not (isinstance(obj, ast.Name) and obj.id == "self"):    # an object's own attribute is no config read
                names.add(k)
            if (p := key_of(obj)) is not None:
                pairs.add((p, k))
            if isinstance(obj, ast.Name):
                pairs.add((obj.id, k))      # a variable named after its section: ``def env_options(sim): sim.cameras``
                if obj.id in alias:
                    pairs.add((alias[obj.id], k))
                if obj.id in annotated:
                    typed.add((annotated[obj.id], k))

    for path in sorted(f for r in roots for f in r.rglob("*.py")):
        if path.name == "config.py" and path.parent.name == "tgm":
            continue
        tree = ast.parse(path.read_text())
        scan(tree)
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                scan(node)
    return pairs, names, typed


def unread_keys(root=None) -> list[str]:
    """Leaf keys of ``ExperimentConfig`` that no code under ``root`` (default: the tgm, flows and reports packages) reads. A key counts as read
    when it is accessed through its parent (``cfg.sim.cameras``, ``tc = cfg.train; tc.steps``,
    ``d = cfg_json["demos"]; d["seed"]``), on a parameter annotated with its class, or - for a key name that no
    other config class uses - by name anywhere."""
    from collections import Counter
    from pathlib import Path

    from tgm.config import ExperimentConfig

    repo = Path(__file__).resolve().parent.parent
    roots = [Path(root)] if root else [repo / "tgm", repo / "flows", repo / "reports"]
    leaves = _leaf_keys(ExperimentConfig)
    name_count = Counter(k.rsplit(".", 1)[-1] for k in leaves)
    pairs, names, typed = _config_reads(roots)
    out = []
    for dotted, cls in leaves.items():
        parts = dotted.split(".")
        key, parent = parts[-1], (parts[-2] if len(parts) > 1 else None)
        read = ((parent is not None and (parent, key) in pairs) or (cls.__name__, key) in typed
                or (name_count[key] == 1 and key in names) or (parent is None and key in names))
        if not read:
            out.append(dotted)
    return out


def test_every_config_key_is_read_by_the_code_it_configures():
    missing = [k for k in unread_keys() if k not in UNREAD_KEY_EXCEPTIONS]
    assert not missing, f"config keys no code reads (wire them into the code they configure or delete them): {missing}"
    stale = [k for k in UNREAD_KEY_EXCEPTIONS if k not in unread_keys()]
    assert not stale, f"exceptions that are read after all (drop them from UNREAD_KEY_EXCEPTIONS): {stale}"


def test_the_key_scan_sees_reads_through_their_section_only(tmp_path):
    (tmp_path / "reader.py").write_text(
        "def f(cfg, sim, cfg_json):\n"
        "    tc = cfg.train\n"
        "    d = cfg_json['demos']\n"
        "    return cfg.sim.cameras, sim.image_size, tc.steps, d['max_attempts_factor']\n"
        "class World:\n"
        "    def g(self):\n"
        "        return self.physics_hz\n")
    unread = unread_keys(tmp_path)
    for k in ("sim.cameras", "sim.image_size", "train.steps", "demos.max_attempts_factor"):
        assert k not in unread, k
    for k in ("sim.physics_hz", "sim.control_hz", "train.lr", "demos.seed"):
        assert k in unread, k


def test_a_presets_training_seeds_are_the_studys_and_never_part_of_a_policys_key(tmp_path):
    from tgm.config import policy_config
    from tgm.core.io import write_manifest
    from tgm_flows.spec import check_train_seeds
    from tgm.train.stage import TRAIN

    study = load_config("study", "full")
    assert check_train_seeds(None, study) == list(range(6)) and check_train_seeds([4], study) == [4]
    assert check_train_seeds(None, load_config("quick", "full")) == [0]
    one = load_config("study", "full", ["train.seeds=[0]"])
    write_manifest(tmp_path, {"stage_key": "r"})     # a finished replay folder, as the key reads its identity
    key = lambda cfg, seed=0: TRAIN.key(policy_config(cfg, seed).model_dump(mode="json"), {"replay": tmp_path})  # noqa: E731
    assert key(study) == key(one)                      # seed 0's policy is the same whichever seeds the study has
    assert key(study) != key(study, 1)
    with pytest.raises(ConfigError):
        load_config("study", "full", ["train.seeds=[]"])
