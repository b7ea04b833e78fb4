"""Strict configs and checked inputs (issue 18): no type coercion, YAML 1.2 scalars, flags applied before
validation, count flags, the cost warning, condition metadata and LiDAR sweeps a frame does not have."""

from __future__ import annotations

import json
import logging
import shutil
import types
import typing
from pathlib import Path

import numpy as np
import pytest
from pydantic import BaseModel, ValidationError

from helpers import SMALL_BUILD_CONFIG
from zod_sam_dataset import cli
from zod_sam_dataset.builders.build import build_zod, prepare_run
from zod_sam_dataset.builders.commands import build_config
from zod_sam_dataset.config import (
    COST_WARNING_FACTOR,
    BoxPredictorConfig,
    ConfigError,
    GrabCutPredictorConfig,
    IseautoBuildConfig,
    LidarConfig,
    PromptConfig,
    SamPredictorConfig,
    ZodBuildConfig,
    ZodSourceConfig,
    canonical_json,
    config_hash,
    load_config,
    parse_config,
    predictor_cost_factor,
)
from zod_sam_dataset.errors import UsageError
from zod_sam_dataset.sources.frame import FrameError
from zod_sam_dataset.sources.synthetic.world import _WEATHER_BY_CONDITION
from zod_sam_dataset.sources.zod import ZOD_TIMES_OF_DAY, ZOD_WEATHERS, ZodSource
from zod_sam_dataset.training.config import AugmentConfig, TrainConfig

MINI = ZodSourceConfig(version="mini")
PREDICTORS = (SamPredictorConfig, GrabCutPredictorConfig, BoxPredictorConfig)

#: A build config setting fields of every section, with lists for tuples and ints for floats.
RICH_YAML = """
source: {version: mini, anonymization: dnat}
prompts: {top_k: 50, max_aspect: 6, min_size: {vehicle: 20, sign: 10.5, cyclist: 12, pedestrian: 12}, skip_unclear: true}
predictor: {backend: sam, sam_checkpoint: /x/sam.pth, working_long_side: 512, batch_size: 8, mask_threshold: -0.5, device: cuda:1}
fusion: {priority: [cyclist, pedestrian, sign, vehicle]}
geometry: {output_short_side: 180, square_size: 96}
lidar: {num_before: 2, num_after: 0, x_range: [-30, 30.5], z_range: [0, 80], max_depth: 1e2, margin_px: 5}
split_seed: 12345
split_fractions: [0.6, 0.2, 0.2]
"""

#: config_hash of build configs as the lax (pre-strict) parser gave them: the fingerprints of existing
#: datasets, which strict parsing must not move.
# SAM configs changed on purpose: issue 21 added the identity fields encoder and encoder_batch, issue 23 threads;
# the ZOD configs once more: issue 19 added their `dataset` field ("zod-sam", as Iseauto configs always had).
PINNED_HASHES = {
    "zod": "e566fcad781fad1a68dfbe6ceb26904f4e6c8cbcc620ccce5197dbbc49425474",
    "zod_grabcut": "86a96264886b2528a13e705a149ba36881bbad682246c9dc2875e7a771e74422",
    "zod_box": "fb270c21b91ef75ac7fad84041138e449d9402923cf1cef34dc1907061954869",
    "iseauto": "5cdc0906b64e75322c93593c0dd809921b9470661a725f274c8c79a47056163e",
    "iseauto_grabcut": "3d6b84db1b994bb423391edf48b885993a9d732efb79330b4100232dc685084d",
    "rich_yaml": "efcdaf26632d2ba7b0eef0e4b88f614dd8a1175462005043797a63825800a83d",
}


def test_existing_configs_keep_their_canonical_json_and_hash(tmp_path):
    (tmp_path / "rich.yaml").write_text(RICH_YAML)
    rich = load_config(tmp_path / "rich.yaml")
    configs = {
        "zod": ZodBuildConfig(),
        "zod_grabcut": ZodBuildConfig(predictor=GrabCutPredictorConfig()),
        "zod_box": ZodBuildConfig(predictor=BoxPredictorConfig()),
        "iseauto": IseautoBuildConfig(),
        "iseauto_grabcut": IseautoBuildConfig(predictor=GrabCutPredictorConfig()),
        "rich_yaml": rich,
    }
    assert {name: config_hash(config) for name, config in configs.items()} == PINNED_HASHES
    (tmp_path / "rich.json").write_text(canonical_json(rich))
    assert canonical_json(load_config(tmp_path / "rich.json")) == canonical_json(rich)
    assert rich.lidar.x_range == (-30.0, 30.5) and rich.lidar.max_depth == 100.0 and rich.prompts.max_aspect == 6.0


def test_a_recipe_file_gives_the_config_built_in_python(tmp_path):
    recipe = tmp_path / "r.yaml"
    recipe.write_text("model: clft_tiny\nepochs: 3\nlr: 1.0e-3\naugment: {crop_scale: [0.5, 1], hflip_p: 0}\nrgb_mean: [0.5, 0.5, 0.5]\npatience: null\n")
    loaded = load_config(recipe, TrainConfig)
    built = TrainConfig(model="clft_tiny", epochs=3, lr=1e-3, augment=AugmentConfig(crop_scale=(0.5, 1.0), hflip_p=0.0),
                        rgb_mean=(0.5, 0.5, 0.5), patience=None)
    assert loaded == built and canonical_json(loaded) == canonical_json(built)


@pytest.mark.parametrize(
    "text, value",
    [
        ("on", "on"), ("off", "off"), ("yes", "yes"), ("no", "no"), ("y", "y"), ("1:30", "1:30"), ("1_000", "1_000"),
        ("2024-01-01", "2024-01-01"), ("0b101", "0b101"), ("=", "="),
        ("true", True), ("False", False), ("TRUE", True), ("~", None), ("null", None), ("", None),
        ("012", 12), ("-0", 0), ("+7", 7), ("0o17", 15), ("0x1F", 31),
        ("1e3", 1000.0), ("1.", 1.0), (".5", 0.5), ("-2.5E-1", -0.25), (".inf", float("inf")), ("-.Inf", float("-inf")),
        ('"75"', "75"), ("'true'", "true"),
    ],
)
def test_yaml_is_read_with_the_yaml_1_2_core_schema(text, value, tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text(f"value: {text}\n")
    from zod_sam_dataset.config import read_config_file

    read = read_config_file(path)["value"]
    assert read == value and type(read) is type(value)


def test_yaml_nan_and_merge_keys(tmp_path):
    from zod_sam_dataset.config import read_config_file

    path = tmp_path / "c.yaml"
    path.write_text("a: .nan\nb: &x {c: 1}\nd:\n  <<: *x\n")
    data = read_config_file(path)
    assert data["a"] != data["a"] and data["d"] == {"<<": {"c": 1}}  # NaN; a merge key is a plain key


@pytest.mark.parametrize("text, message", [("!!int 1:30", "'1:30' is not a YAML 1.2 int"), ("!!bool yes", "'yes' is not a YAML 1.2 bool"),
                                           ("!!float 1:30", "'1:30' is not a YAML 1.2 float")])
def test_explicit_tags_follow_the_core_schema_too(text, message, tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text(f"split_seed: {text}\n")
    with pytest.raises(ConfigError, match=f"malformed config file {path}: {message}"):
        load_config(path)


def _scalar_kind(annotation) -> str | None:
    """'int', 'float', 'str' or 'bool' for a field of that type (or Optional of it), else None."""
    optional = isinstance(annotation, types.UnionType) or typing.get_origin(annotation) is typing.Union
    args = [a for a in typing.get_args(annotation) if a is not type(None)] if optional else [annotation]
    return args[0].__name__ if len(args) == 1 and args[0] in (int, float, str, bool) else None


def _scalar_fields(model: type[BaseModel], prefix: tuple[str, ...] = ()):
    """(path, kind) of every int/float/str/bool field of ``model`` and its sub-configs (the predictor: each backend's)."""
    for name, field in model.model_fields.items():
        if name == "predictor":
            for backend in PREDICTORS:
                for path, kind in _scalar_fields(backend):
                    yield (*prefix, name, backend().backend, *path), kind
        elif isinstance(field.annotation, type) and issubclass(field.annotation, BaseModel):
            yield from _scalar_fields(field.annotation, (*prefix, name))
        elif (kind := _scalar_kind(field.annotation)) is not None:
            yield (*prefix, name), kind


#: Values each kind of field must refuse, none of them coerced.
WRONG = {
    "int": ["7", True, 7.0, "1:30", "on"],
    "float": ["0.5", True, "nan"],
    "str": [7, 0.5, True],
    "bool": [1, 0, "true", "yes", "on"],
}


def _data_setting(path: tuple[str, ...], value) -> dict:
    """Config data setting the field at ``path`` (from :func:`_scalar_fields`) to ``value``."""
    if path[0] == "predictor":
        return {"predictor": {"backend": path[1], path[2]: value}}
    data = value
    for part in reversed(path):
        data = {part: data}
    return data


@pytest.mark.parametrize("cls", [ZodBuildConfig, IseautoBuildConfig, TrainConfig], ids=lambda c: c.__name__)
def test_every_scalar_field_refuses_values_of_another_type(cls):
    fields = list(_scalar_fields(cls))
    assert {kind for _, kind in fields} >= ({"int", "float", "str", "bool"} if cls is not IseautoBuildConfig else {"int", "float", "str"})
    assert len(fields) >= {ZodBuildConfig: 36, IseautoBuildConfig: 17, TrainConfig: 24}[cls]
    for path, kind in fields:
        for wrong in WRONG[kind]:
            with pytest.raises(ConfigError) as info:
                parse_config(cls, _data_setting(path, wrong), origin="t.yaml")
            message = str(info.value)
            assert message.startswith(f"invalid config t.yaml: {'.'.join(path)}: Input should be a valid "), (path, wrong, message)
            assert message.endswith(f"(got {wrong!r})") and "\n" not in message


@pytest.mark.parametrize(
    "cls, data, message",
    [
        (ZodBuildConfig, {"lidar": {"x_range": ["-50", 50]}}, "lidar.x_range.0: Input should be a valid number (got '-50')"),
        (ZodBuildConfig, {"split_fractions": [0.5, True, 0.25]}, "split_fractions.1: Input should be a valid number (got True)"),
        (ZodBuildConfig, {"prompts": {"min_size": {"vehicle": "30", "sign": 15, "cyclist": 15, "pedestrian": 15}}},
         "prompts.min_size.vehicle: Input should be a valid number (got '30')"),
        (ZodBuildConfig, {"prompts": {"class_map": {"Vehicle": 2}}}, "prompts.class_map.Vehicle: Input should be a valid string (got 2)"),
        (ZodBuildConfig, {"fusion": {"priority": [5, "cyclist", "sign", "vehicle"]}}, "fusion.priority.0: Input should be a valid string (got 5)"),
        (IseautoBuildConfig, {"lidar": {"z_range": [0, "1e2"]}}, "lidar.z_range.1: Input should be a valid number (got '1e2')"),
        (TrainConfig, {"augment": {"crop_scale": ["0.2", 1]}}, "augment.crop_scale.0: Input should be a valid number (got '0.2')"),
        (TrainConfig, {"rgb_std": [1, 1, False]}, "rgb_std.2: Input should be a valid number (got False)"),
    ],
)
def test_items_of_lists_and_mappings_are_strict_too(cls, data, message):
    with pytest.raises(ConfigError) as info:
        parse_config(cls, data, origin="t.yaml")
    assert str(info.value) == f"invalid config t.yaml: {message}"


def test_python_constructors_are_strict_too():
    with pytest.raises(ValidationError, match="valid integer"):
        PromptConfig(top_k="75")
    with pytest.raises(ValidationError, match="valid number"):
        LidarConfig(max_depth=True)
    assert LidarConfig(max_depth=100).max_depth == 100.0 and ZodBuildConfig(predictor={"backend": "box"}).predictor == BoxPredictorConfig()


@pytest.mark.parametrize(
    "data, message",
    [
        ({"prompts": {"class_map": {1: "vehicle"}}}, "prompts.class_map: key 1 is not a string"),
        ({"lidar": {"x_range": [b"\x00", 1]}}, "lidar.x_range.0: a bytes value (b'\\x00') is not config data"),
        ({"split_fractions": {0.5, 0.25}}, "split_fractions: a set value"),
    ],
)
def test_keys_and_values_that_are_not_json_data_are_refused(data, message):
    with pytest.raises(ConfigError) as info:
        parse_config(ZodBuildConfig, data)
    assert str(info.value).startswith(f"invalid config <dict>: {message}")


def test_deep_nesting_is_a_config_error_not_a_crash():
    data: dict = {}
    place = data
    for _ in range(100_000):
        place = place.setdefault("x", {})
    with pytest.raises(ConfigError, match="invalid config <dict>"):
        parse_config(ZodBuildConfig, data)


@pytest.mark.parametrize(
    "argv, text",
    [
        (["train", "--dataset", "d", "--recipe", "{file}"], "epochs: \"3\"\n"),
        (["train", "--dataset", "d", "--recipe", "{file}"], "seed: 1:30\n"),
        (["build", "iseauto", "{out}", "--predictor", "box", "--config", "{file}"], "split_seed: on\n"),
    ],
)
def test_train_recipes_and_iseauto_configs_are_strict_on_the_command_line(argv, text, tmp_path, capsys):
    path = tmp_path / "c.yaml"
    path.write_text(text)
    argv = [a.format(file=path, out=tmp_path / "out") for a in argv]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    field, _, value = text.strip().partition(": ")
    assert err.startswith(f"zod-sam: error: invalid config {path}") and f"{field}: Input should be a valid integer (got {value.strip(chr(34))!r})" in err
    assert err.count("\n") == 1 and not (tmp_path / "out").exists()


def _config_of(argv: list[str], cls=ZodBuildConfig, default_backend="sam"):
    return build_config(cli.make_parser().parse_args(argv), default_backend, cls)


@pytest.mark.parametrize("kind, cls", [("zod", ZodBuildConfig), ("iseauto", IseautoBuildConfig)])
def test_the_predictor_flag_applies_before_the_file_is_validated(kind, cls, tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("predictor: {grabcut_iterations: 12}\n")
    config = _config_of(["build", kind, "out", "--predictor", "grabcut", "--config", str(path)], cls)
    assert config.predictor == GrabCutPredictorConfig(grabcut_iterations=12)
    assert _config_of(["build", kind, "out", "--config", str(path)], cls, default_backend="grabcut").predictor.grabcut_iterations == 12
    with pytest.raises(ConfigError) as info:  # validated as the default backend (sam with a root): named with the file
        _config_of(["build", kind, "out", "--config", str(path)], cls)
    assert str(info.value) == f"invalid config {path}: predictor.sam.grabcut_iterations: Extra inputs are not permitted"


def test_flags_override_the_file_and_errors_name_file_flags_and_field(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("source: {version: full}\npredictor: {backend: sam, sam_checkpoint: /x.pth, working_long_side: 512}\n")
    config = _config_of(["build", "zod", "out", "--zod-version", "mini", "--sam-model", "vit_b", "--config", str(path)])
    assert (config.source.version, config.predictor.sam_model, config.predictor.sam_checkpoint) == ("mini", "vit_b", "/x.pth")
    with pytest.raises(ConfigError) as info:
        _config_of(["build", "zod", "out", "--predictor", "box", "--zod-version", "mini", "--config", str(path)])
    assert str(info.value) == (f"invalid config {path} with --predictor box --zod-version mini: "
                               "predictor.box.sam_checkpoint: Extra inputs are not permitted")
    path.write_text("predictor: {backend: grabcut}\n")
    with pytest.raises(UsageError, match=r"--sam-model applies to --predictor sam, hq_sam, sam2 only \(the predictor is grabcut\)"):
        _config_of(["build", "zod", "out", "--sam-model", "vit_b", "--config", str(path)])
    path.write_text("predictor: 5\nsource: [mini]\n")  # sections that are not mappings stay refused
    with pytest.raises(ConfigError, match=r"source: Input should be an object; predictor: backend must be one of 'sam', 'hq_sam', 'sam2', 'grabcut', 'box'$"):
        _config_of(["build", "zod", "out", "--predictor", "box", "--zod-version", "mini", "--config", str(path)])


def _actions(parser):
    """(prog, action) of every option of ``parser`` and its subcommands."""
    for action in parser._actions:
        yield parser.prog, action
        if isinstance(action, type(parser._subparsers._group_actions[0])) if parser._subparsers else False:
            for sub in action.choices.values():
                yield from _actions(sub)


def test_every_integer_flag_has_a_checked_range():
    from zod_sam_dataset.argtypes import non_negative_int, positive_int

    integer_flags = {(prog, a.option_strings[0]): a.type for prog, a in _actions(cli.make_parser()) if a.type in (int, positive_int, non_negative_int)}
    assert not [flag for flag, kind in integer_flags.items() if kind is int]
    assert integer_flags[("zod-sam eval", "--num-workers")] is non_negative_int and integer_flags[("zod-sam train", "--num-workers")] is non_negative_int
    assert len(integer_flags) >= 20


@pytest.mark.parametrize(
    "argv, message",
    [
        (["eval", "--dataset", "d", "--model", "m", "--output", "o", "--num-workers", "-5"], "argument --num-workers: expected an integer >= 0, got '-5'"),
        (["eval", "--dataset", "d", "--model", "m", "--output", "o", "--batch-size", "0"], "argument --batch-size: expected a positive integer, got '0'"),
        (["train", "--dataset", "d", "--num-workers", "-5"], "argument --num-workers: expected an integer >= 0, got '-5'"),
        (["train", "--dataset", "d", "--epochs", "0"], "argument --epochs: expected a positive integer, got '0'"),
        (["train", "--dataset", "d", "--seed", "-1"], "argument --seed: expected an integer >= 0, got '-1'"),
        (["train", "--dataset", "d", "--keep-best", "1.5"], "argument --keep-best: expected a positive integer, got '1.5'"),
        (["bench", "--model", "m", "--runs", "0"], "argument --runs: expected a positive integer, got '0'"),
        (["bench", "--model", "m", "--warmup", "-1"], "argument --warmup: expected an integer >= 0, got '-1'"),
        (["build", "zod", "o", "--num-proc", "-2"], "argument --num-proc: expected a positive integer, got '-2'"),
        (["build", "iseauto", "o", "--batch-frames", "٣"], "argument --batch-frames: expected a positive integer, got '٣'"),
        (["synth", "zod", "o", "--seed", "-1"], "argument --seed: expected an integer >= 0, got '-1'"),
    ],
)
def test_negative_or_zero_counts_are_refused_naming_the_flag(argv, message, capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(argv)
    assert info.value.code == 2
    assert capsys.readouterr().err.splitlines()[-1].endswith(f"error: {message}")


def test_the_cost_estimate_follows_iterations_working_area_and_margin():
    assert predictor_cost_factor(GrabCutPredictorConfig()) == predictor_cost_factor(SamPredictorConfig()) == 1.0
    assert predictor_cost_factor(GrabCutPredictorConfig(grabcut_iterations=100, working_long_side=8192)) == pytest.approx(100 / 3 * 8**2)
    assert predictor_cost_factor(GrabCutPredictorConfig(grabcut_roi_margin=1.5)) == pytest.approx((4 / 2) ** 2)
    assert predictor_cost_factor(BoxPredictorConfig(working_long_side=512)) == 0.25


@pytest.mark.parametrize(
    "predictor, warned",
    [
        (GrabCutPredictorConfig(grabcut_iterations=100, working_long_side=8192), "working_long_side 8192, grabcut_iterations 100: about 2133x"),
        (GrabCutPredictorConfig(grabcut_iterations=100), "grabcut_iterations 100: about 33x"),
        (BoxPredictorConfig(working_long_side=4096), "working_long_side 4096: about 16x"),
        (GrabCutPredictorConfig(), None),
        (GrabCutPredictorConfig(grabcut_iterations=30), None),  # 10x: at the threshold, not above
        (SamPredictorConfig(working_long_side=2048), None),
    ],
)
@pytest.mark.parametrize("cls", [ZodBuildConfig, IseautoBuildConfig])
def test_a_costly_predictor_is_warned_about_once_when_a_build_starts(predictor, warned, cls, caplog):
    with caplog.at_level(logging.WARNING, logger="zod_sam_dataset"):
        prepare_run(cls(predictor=predictor), 1, None)  # the start of every build, before any frame
    lines = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    if warned is None:
        assert lines == []
    else:
        assert len(lines) == 1 and warned in lines[0] and f"warned above {COST_WARNING_FACTOR:g}x" in lines[0]


def test_the_cost_warning_is_one_stderr_line_before_the_build_refuses(small_zod_tree, tmp_path, capsys):
    root, _ = small_zod_tree
    config, frames = tmp_path / "costly.yaml", tmp_path / "frames.txt"
    config.write_text("predictor: {grabcut_iterations: 100, working_long_side: 8192}\n")
    frames.write_text("999999\n")  # not in the tree: refused before any frame is read
    assert cli.main(["build", "zod", str(tmp_path / "out"), "--zod-root", str(root), "--predictor", "grabcut",
                     "--config", str(config), "--frames", str(frames)]) == 2
    warning, error = capsys.readouterr().err.splitlines()
    assert warning.startswith("zod-sam: WARNING zod_sam_dataset.config: predictor grabcut with working_long_side 8192, grabcut_iterations 100")
    assert error.startswith("zod-sam: error: ") and "999999" in error


def test_condition_allow_lists_are_pinned_and_cover_the_synthetic_trees():
    assert ZOD_TIMES_OF_DAY == ("day", "night", "twilight")
    assert ZOD_WEATHERS == ("clear-day", "clear-night", "cloudy", "fog", "partly-cloudy-day", "partly-cloudy-night", "rain", "sleet", "snow", "wind")
    assert {w for weathers in _WEATHER_BY_CONDITION.values() for w in weathers} <= set(ZOD_WEATHERS)


def _set_metadata(root: Path, frame_id: str, **fields) -> Path:
    path = root / "single_frames" / frame_id / "metadata.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), **fields}))
    return path


#: (field, value in metadata.json, reason): the devkit (dataclass-wizard) reads any JSON value into a string.
HOSTILE_METADATA = [
    ("time_of_day", {"x": [1, 2]}, "metadata time_of_day \"{'x': [1, 2]}\" is not one of day, night, twilight"),
    ("scraped_weather", "tornado", "metadata scraped_weather 'tornado' is not one of clear-day, clear-night"),
    ("time_of_day", "Night", "metadata time_of_day 'Night' is not one of"),
    ("scraped_weather", 5, "metadata scraped_weather '5' is not one of"),
]


@pytest.fixture(scope="module")
def hostile_build(small_zod_tree, tmp_path_factory):
    """A build of the small tree with hostile metadata in four frames and ``lidar.num_before: 50``."""
    source, ids = small_zod_tree
    root = tmp_path_factory.mktemp("hostile_metadata") / "zod"
    shutil.copytree(source, root)
    paths = {ids[i]: _set_metadata(root, ids[i], **{field: value}) for i, (field, value, _) in enumerate(HOSTILE_METADATA)}
    config = SMALL_BUILD_CONFIG.model_copy(update={"lidar": LidarConfig(num_before=50)})
    out = root.parent / "out"
    report = build_zod(out, config, zod_root=root, frames=None, geometries=("frames-384",))
    return out, report, ids, paths


def test_unknown_condition_metadata_is_a_recorded_skip_naming_file_and_value(hostile_build):
    out, report, ids, paths = hostile_build
    skipped = {s["frame_id"]: s for s in report["skipped"]}
    assert sorted(skipped) == sorted(ids[: len(HOSTILE_METADATA)]) and report["built"] == len(ids) - len(HOSTILE_METADATA)
    for frame_id, (_, _, reason) in zip(ids, HOSTILE_METADATA):
        assert reason in skipped[frame_id]["reason"] and Path(skipped[frame_id]["file"]).name == "metadata.json"
        assert frame_id in skipped[frame_id]["file"]


def test_fewer_sweeps_than_asked_are_a_note_of_each_built_frame(hostile_build):
    out, report, ids, _ = hostile_build
    built = ids[len(HOSTILE_METADATA):]
    note = "fewer LiDAR sweeps than lidar.num_before/num_after ask (50 before asked, 1 available): aggregated the key sweep and 2 neighbour(s)"
    assert {frame_id: report["notes"].get(frame_id) for frame_id in built} == {frame_id: [note] for frame_id in built}
    assert json.loads((out / "manifest.json").read_text())["config"]["lidar"]["num_before"] == 50


@pytest.mark.parametrize(
    "num_before, num_after, note",
    [(1, 1, None), (0, 0, None), (50, 1, "(50 before asked, 1 available): aggregated the key sweep and 2 neighbour(s)"),
     (2, 3, "(2 before asked, 1 available; 3 after asked, 1 available): aggregated the key sweep and 2 neighbour(s)")],
)
def test_the_sweep_note_says_what_the_devkit_aggregated(num_before, num_after, note, small_zod_tree):
    root, ids = small_zod_tree
    read = ZodSource(root, MINI, LidarConfig(num_before=num_before, num_after=num_after)).read(ids[0])
    every = ZodSource(root, MINI, LidarConfig(num_before=1, num_after=1)).read(ids[0])
    sweep_notes = [n for n in read.notes if "sweeps" in n]
    assert sweep_notes == ([] if note is None else [f"fewer LiDAR sweeps than lidar.num_before/num_after ask {note}"])
    if note is not None:  # the devkit took all three sweeps there are: the same points as asking for them
        assert np.array_equal(read.lidar_points, every.lidar_points)
    elif num_before == 0:
        assert len(read.lidar_points) < len(every.lidar_points)


def test_the_condition_check_reads_the_devkit_metadata(small_zod_tree, tmp_path):
    source, ids = small_zod_tree
    root = tmp_path / "zod"
    shutil.copytree(source, root)
    path = _set_metadata(root, ids[0], time_of_day=None)
    with pytest.raises(FrameError) as info:
        ZodSource(root, MINI).read(ids[0], with_lidar=False)
    assert str(info.value) == f"frame {ids[0]} ({path}): metadata time_of_day '' is not one of day, night, twilight"  # null
    frame = ZodSource(root, MINI).read(ids[1], with_lidar=False)
    assert frame.time_of_day in ZOD_TIMES_OF_DAY and frame.scraped_weather in ZOD_WEATHERS
