"""Configs: the defaults of docs/method.md, validation messages naming the field, file loading, canonical dump and hash."""

import json
import subprocess
import sys

import pytest
from pydantic import BaseModel

from zod_sam_dataset.config import (
    CameraLabelConfig,
    ConfigError,
    FusionConfig,
    LidarConfig,
    BoxPredictorConfig,
    GrabCutPredictorConfig,
    SamPredictorConfig,
    PromptConfig,
    ZodBuildConfig,
    canonical_json,
    config_hash,
    load_config,
    identity_dict,
    parse_config,
    predictor_config,
    runtime_dict,
    with_runtime,
)


def test_defaults_are_the_spec_numbers():
    prompts = PromptConfig()
    assert prompts.min_size == {"vehicle": 30.0, "sign": 15.0, "cyclist": 15.0, "pedestrian": 15.0}
    assert (prompts.max_size_fraction, prompts.max_aspect, prompts.dedup_iou, prompts.top_k) == (0.4, 8.0, 0.3, 75)
    predictor = SamPredictorConfig()
    assert (predictor.backend, predictor.sam_model, predictor.working_long_side, predictor.batch_size) == ("sam", "vit_h", 1024, None)
    assert FusionConfig().priority == ("pedestrian", "cyclist", "sign", "vehicle")
    assert CameraLabelConfig().small_component_action == "keep"
    lidar = LidarConfig()
    assert (lidar.num_before, lidar.num_after, lidar.margin_px, lidar.density_window) == (1, 1, 10.0, 7)
    assert (lidar.ignore_density_below, lidar.object_density_min, lidar.object_depth_max) == (0.25, 0.12, 60.0)


@pytest.mark.parametrize(
    "data, field",
    [
        ({"prompts": {"dedup_iou": 1.5}}, "prompts.dedup_iou"),
        ({"prompts": {"top_k": -1}}, "prompts.top_k"),
        ({"prompts": {"min_size": {"vehicle": -3, "sign": 15, "cyclist": 15, "pedestrian": 15}}}, "prompts.min_size"),
        ({"prompts": {"class_map": {"Vehicle": "truck"}}}, "prompts.class_map"),
        ({"fusion": {"priority": ["pedestrian", "cyclist", "sign", "lorry"]}}, "fusion.priority"),
        ({"predictor": {"backend": "magic"}}, "predictor: backend must be one of"),
        ({"lidar": {"x_range": [5, -5]}}, "lidar.x_range"),
        ({"camera_labels": {"small_component_action": "erase"}}, "camera_labels.small_component_action"),
        ({"prompts": {"typo_field": 1}}, "prompts.typo_field"),
    ],
)
def test_invalid_values_name_the_field(data, field):
    with pytest.raises(ConfigError) as info:
        parse_config(ZodBuildConfig, data)
    assert field in str(info.value)


def test_unknown_class_name_is_named():
    with pytest.raises(ConfigError, match="lorry"):
        parse_config(ZodBuildConfig, {"fusion": {"priority": ["pedestrian", "cyclist", "sign", "lorry"]}})


def test_yaml_and_json_files_load_to_the_same_config(tmp_path):
    (tmp_path / "c.yaml").write_text("prompts:\n  top_k: 50\npredictor:\n  backend: box\n")
    (tmp_path / "c.json").write_text(json.dumps({"prompts": {"top_k": 50}, "predictor": {"backend": "box"}}))
    from_yaml = load_config(tmp_path / "c.yaml")
    from_json = load_config(tmp_path / "c.json")
    assert from_yaml == from_json
    assert from_yaml.prompts.top_k == 50 and from_yaml.predictor.backend == "box"


def test_bad_files_give_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "absent.yaml")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ConfigError, match="malformed"):
        load_config(tmp_path / "bad.json")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_config(tmp_path / "list.yaml")


def test_canonical_json_round_trips_and_writes_every_default():
    config = ZodBuildConfig()
    text = canonical_json(config)
    assert parse_config(ZodBuildConfig, json.loads(text)) == config
    assert '"dedup_iou":0.3' in text and " " not in text


def test_hash_changes_with_any_field_and_is_stable_across_processes():
    base = ZodBuildConfig()
    changed = parse_config(ZodBuildConfig, {"camera_labels": {"small_component_action": "ignore"}})
    assert config_hash(base) != config_hash(changed)
    code = "from zod_sam_dataset.config import ZodBuildConfig, config_hash; print(config_hash(ZodBuildConfig()))"
    other = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert other == config_hash(base)


def _float_fields(model, prefix=""):
    """Dotted names of every plain float field of ``model`` and its sub-configs (predictor: the SAM one)."""
    for name, field in type(model).model_fields.items():
        value = getattr(model, name)
        if isinstance(value, BaseModel):
            yield from _float_fields(value, f"{prefix}{name}.")
        elif field.annotation in (float, "float"):
            yield f"{prefix}{name}"


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")], ids=["nan", "inf", "-inf"])
def test_every_float_field_refuses_non_finite_values(bad):
    names = list(_float_fields(ZodBuildConfig()))
    assert "predictor.mask_threshold" in names and "lidar.max_depth" in names and len(names) >= 12
    for dotted in names:
        section, field = dotted.split(".")
        with pytest.raises(ConfigError, match=f"{field}: Input should be a finite number"):
            parse_config(ZodBuildConfig, {section: {field: bad}})


def test_identity_leaves_out_the_run_time_fields_and_joins_back():
    config = parse_config(ZodBuildConfig, {"predictor": {"sam_checkpoint": "/w/sam.pth", "device": "cuda:1", "batch_size": 8}})
    identity, runtime = identity_dict(config), runtime_dict(config)
    assert set(identity["predictor"]) == {
        "backend", "working_long_side", "sam_model", "mask_threshold", "autocast", "encoder", "encoder_batch", "batch_size", "threads"
    }  # the decoder's chunk and the forwards' thread count round the logits (issue 23)
    assert runtime == {"predictor": {"sam_checkpoint": "/w/sam.pth", "sam_checkpoint_sha256": None, "device": "cuda:1"}}
    assert parse_config(ZodBuildConfig, with_runtime(identity, runtime)) == config
    assert runtime_dict(parse_config(ZodBuildConfig, {"predictor": {"backend": "box"}})) == {}


def test_the_predictor_union_is_chosen_by_backend():
    assert isinstance(predictor_config(), SamPredictorConfig)
    assert isinstance(predictor_config(backend="grabcut", grabcut_iterations=2), GrabCutPredictorConfig)
    assert isinstance(parse_config(ZodBuildConfig, {"predictor": {"backend": "box"}}).predictor, BoxPredictorConfig)
    with pytest.raises(ConfigError, match="predictor.box.grabcut_iterations: Extra inputs are not permitted"):
        parse_config(ZodBuildConfig, {"predictor": {"backend": "box", "grabcut_iterations": 3}})
    with pytest.raises(ConfigError, match="predictor.grabcut.device: Extra inputs are not permitted"):
        parse_config(ZodBuildConfig, {"predictor": {"backend": "grabcut", "device": "cuda"}})


@pytest.mark.parametrize("device, ok", [("cpu", True), ("cuda", True), ("cuda:3", True), ("mps", True), ("banana", False), ("cuda:x", False), ("cuda:١", False)])
def test_device_strings_are_checked(device, ok):
    data = {"predictor": {"device": device}}
    if ok:
        assert parse_config(ZodBuildConfig, data).predictor.device == device
    else:
        with pytest.raises(ConfigError, match="is not a device: use cpu, cuda, cuda:N or mps"):
            parse_config(ZodBuildConfig, data)


def test_duplicate_keys_are_refused_in_json_and_yaml(tmp_path):
    (tmp_path / "dup.json").write_text('{"split_seed": 1, "split_seed": 2}')
    with pytest.raises(ConfigError, match="key 'split_seed' is given twice"):
        load_config(tmp_path / "dup.json")
    (tmp_path / "dup.yaml").write_text("lidar:\n  num_before: 1\n  num_after: 1\n  num_before: 3\n")
    with pytest.raises(ConfigError, match="key 'num_before' is given twice"):
        load_config(tmp_path / "dup.yaml")


def test_an_oversized_config_file_is_refused_unread(tmp_path):
    from zod_sam_dataset.config import MAX_CONFIG_BYTES

    path = tmp_path / "big.yaml"
    with open(path, "wb") as handle:
        handle.truncate(MAX_CONFIG_BYTES + 1)
    with pytest.raises(ConfigError, match=f"larger than {MAX_CONFIG_BYTES} bytes"):
        load_config(path)
