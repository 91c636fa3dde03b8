"""The trainers' and renderers' command-line options are their configs' fields
(:mod:`semkp_rs.cli.options`): every field an option or excluded by name, the options' defaults
the fields', a default command line the default config, a full one the config it spells, and every
hostile value refused in one line that names the option.

Configs are only built: the trainers and renderers are replaced by functions that check the config
as a run would before its first step (``cfg.check()``, ``check_config``) and record it, so these
tests need no torch, EGL or data and take a second."""

import argparse
import sys
import types
from dataclasses import MISSING, fields

import pytest

import semkp_rs.render.class_renders as class_render_writer
import semkp_rs.render.synthesis as synthesis
from semkp_rs.cli import build_parser, instances, main, rendering, training
from semkp_rs.cli.options import (
    PARSERS,
    add_config_args,
    config_from_args,
    field_default,
    flag_of,
    option_fields,
)
from semkp_rs.config_fields import option
from semkp_rs.datasets.class_renders import ClassRenderConfig
from semkp_rs.estimator_config import EstimatorConfig
from semkp_rs.render.synthesis import SynthesisConfig
from semkp_rs.training.configs import ClassTrainConfig, DetectorTrainConfig, TrainConfig

#: command → (its config class, the fields it offers no option for, its required arguments).
COMMANDS = {
    "train": (TrainConfig, training.TRAIN_EXCLUDED, ["--dataset", "d", "--out", "o"]),
    "train-classes": (ClassTrainConfig, training.CLASS_TRAIN_EXCLUDED, ["--renders", "r", "--out", "o"]),
    "train-detector": (
        DetectorTrainConfig,
        training.DETECTOR_TRAIN_EXCLUDED,
        ["--dataset", "d", "--out", "o"],
    ),
    "render": (
        SynthesisConfig,
        rendering.RENDER_EXCLUDED,
        ["--out", "o", "--models", "m", "--keypoints", "k"],
    ),
    "render-classes": (ClassRenderConfig, rendering.RENDER_CLASSES_EXCLUDED, ["--cad", "c", "--out", "o"]),
}
#: The required fields of each config, as the required arguments above give them.
REQUIRED = {
    TrainConfig: {"dataset": ["d"], "out": "o"},
    ClassTrainConfig: {"renders": ["r"], "out": "o"},
    DetectorTrainConfig: {"datasets": ["d"], "out": "o"},
    SynthesisConfig: {},
    ClassRenderConfig: {},
}


def _command_parser(command: str) -> argparse.ArgumentParser:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[command]


@pytest.fixture
def built(monkeypatch):
    """``main`` with the trainers and renderers replaced: each checks its config as a run would
    before any data, records ``(config, arguments)`` in the returned list and returns."""
    runs = []

    def trainer(cfg, **kwargs):
        cfg.check()
        runs.append((cfg, kwargs))
        return {"val": None}

    def write_dataset(out, models, keypoints, frames, cfg, **kwargs):
        synthesis.check_config(cfg, real_frames=kwargs.get("real_dataset") is not None)
        runs.append((cfg, kwargs))

    def write_class_renders(out, cad, per_model, cfg, **kwargs):
        class_render_writer.check_render_config(cfg)
        runs.append((cfg, kwargs))
        return types.SimpleNamespace(classes={}, renders=[])

    loops = types.SimpleNamespace(train=trainer, train_classes=trainer, train_detector=trainer)
    monkeypatch.setattr(training, "training_module", lambda name, what: loops)
    monkeypatch.setattr(synthesis, "write_dataset", write_dataset)
    monkeypatch.setattr(class_render_writer, "write_class_renders", write_class_renders)
    return runs


@pytest.mark.parametrize("command", COMMANDS)
def test_every_config_field_is_an_option_or_excluded_by_name(command):
    cls, excluded, required = COMMANDS[command]
    names = {f.name for f in fields(cls)}
    assert set(excluded) <= names, set(excluded) - names
    args = _command_parser(command).parse_args(required)
    assert set(args._config_fields[cls]) == names - set(excluded)
    actions = {a.dest: a for a in _command_parser(command)._actions}
    for f in fields(cls):
        assert f.metadata.get("help"), f"{cls.__name__}.{f.name} has no help text"
        if f.name in excluded:
            continue
        action, default, meta = actions[f.name], field_default(f), f.metadata
        assert action.option_strings == [flag_of(f)]
        assert action.help.replace("%%", "%").startswith(meta["help"])
        if meta.get("action") == "store_false":  # --no-pretrained
            assert default is True and action.default is True
        elif default is MISSING or meta.get("action") or "parse" in meta or "default_help" in meta:
            assert action.default is None  # not given: the config keeps its own default
        else:  # a plain default: the option's own, shown in its help unless it is None
            assert action.default == default
            assert default is None or "(default " in action.help


@pytest.mark.parametrize("command", COMMANDS)
def test_the_default_command_line_builds_the_default_config(command, built):
    cls, _, required = COMMANDS[command]
    args = build_parser().parse_args([command, *required])
    assert config_from_args(cls, args) == cls(**REQUIRED[cls])
    assert main([command, *required]) == 0
    ((cfg, _),) = built
    assert cfg == cls(**REQUIRED[cls])


K_ARG = "500,501,320,240"
FULL_COMMAND_LINES = [
    (
        ["train", "--dataset", "a", "--dataset", "b", "--out", "o", "--mix", "0.6,0.4", "--split", "test",
         "--val-dataset", "b", "--val-fraction", "0.1", "--init", "i.pt", "--arch", "lite0",
         "--input-size", "96", "--width", "64", "--frozen-blocks", "2", "--encoder-lr-scale", "0.5",
         "--no-pretrained", "--foreground-weight", "0", "--steps", "10", "--batch-size", "4", "--lr", "0.01",
         "--val-every", "5", "--seed", "3", "--threads", "1", "--device", "cpu", "--resume", "r.pt"],
        TrainConfig(
            dataset=["a", "b"], out="o", mix=[0.6, 0.4], split="test", val_dataset="b", val_fraction=0.1,
            init="i.pt", arch="lite0", input_size=96, width=64, frozen_blocks=2, encoder_lr_scale=0.5,
            pretrained=False, foreground_weight=0.0, steps=10, batch_size=4, lr=0.01, val_every=5, seed=3,
            threads=1, device="cpu",
        ),
        {"resume": "r.pt"},
    ),
    (
        ["train-classes", "--renders", "a", "--renders", "b", "--out", "o", "--val-fraction", "0.1",
         "--arch", "lite0", "--input-size", "64", "--viewpoint-bins", "8", "--viewpoint-weight", "0.1",
         "--steps", "9", "--val-every", "3"],
        ClassTrainConfig(
            renders=["a", "b"], out="o", val_fraction=0.1, arch="lite0", input_size=64, viewpoint_bins=8,
            viewpoint_weight=0.1, steps=9, val_every=3,
        ),
        {"resume": None},
    ),
    (
        ["train-detector", "--dataset", "a", "--dataset", "b", "--image-ids", "0:10", "--image-ids", "all",
         "--mix", "1,2", "--val-dataset", "b", "--val-image-ids", "3:5", "--out", "o", "--width", "160",
         "--height", "128", "--no-pretrained", "--lr", "0.002"],
        DetectorTrainConfig(
            datasets=["a", "b"], out="o", image_ids=["0:10", None], mix=[1.0, 2.0], val_dataset="b",
            val_image_ids="3:5", width=160, height=128, pretrained=False, lr=0.002,
        ),
        {"resume": None},
    ),
    (
        ["render", "--out", "o", "--models", "m", "--keypoints", "k", "--K", K_ARG, "--size", "320x240",
         "--depth", "500:900", "--views", "upper", "--elevation", "0:60", "--photo-prob", "0.5",
         "--real-background-prob", "0.1", "--workers", "1", "--seed", "4"],
        SynthesisConfig(
            K=[[500.0, 0.0, 320.0], [0.0, 501.0, 240.0], [0.0, 0.0, 1.0]], width=320, height=240,
            depth_range=(500.0, 900.0), views="upper", elevation_deg=(0.0, 60.0), background_photo_prob=0.5,
            real_background_prob=0.1,
        ),
        {"seed": 4, "workers": 1},
    ),
    (
        ["render-classes", "--cad", "c", "--out", "o", "--size", "128", "--elevation", "0:30", "--seed", "2"],
        ClassRenderConfig(size=128, elevation_deg=(0.0, 30.0)),
        {"seed": 2},
    ),
]  # fmt: skip


@pytest.mark.parametrize("argv, expected, arguments", FULL_COMMAND_LINES, ids=lambda v: str(v)[:20])
def test_a_full_command_line_builds_the_config_it_spells(built, argv, expected, arguments):
    assert main(argv) == 0
    ((cfg, kwargs),) = built
    assert cfg == expected
    assert {k: kwargs[k] for k in arguments} == arguments


HUGE = str(10**30)
HOSTILE = ["0", "-1", "nan", "inf", "1e400", HUGE, "abc", "2.5", ""]
#: Options whose values are any text (paths, names) at this point, and the device: only torch can
#: check it, when the run starts (``tests/test_cli.py`` has ``--device nonsense``).
FREE_TEXT = {"--dataset", "--renders", "--out", "--split", "--val-dataset", "--init", "--device"}
#: The hostile values some options accept (finite, in the option's domain); every other value of
#: every generated option must be refused.
ACCEPTED = {
    "train": {"--mix": {HUGE, "2.5"}, "--val-fraction": {"0"}, "--frozen-blocks": {"0"},
              "--encoder-lr-scale": {"0", HUGE, "2.5"}, "--foreground-weight": {"0", HUGE, "2.5"},
              "--steps": {HUGE}, "--lr": {HUGE, "2.5"}, "--val-every": {HUGE}, "--seed": {"0"}},
    "train-classes": {"--val-fraction": {"0"}, "--frozen-blocks": {"0"},
                      "--encoder-lr-scale": {"0", HUGE, "2.5"}, "--viewpoint-bins": {"0"},
                      "--viewpoint-weight": {"0", HUGE, "2.5"}, "--steps": {HUGE}, "--lr": {HUGE, "2.5"},
                      "--val-every": {HUGE}, "--seed": {"0"}},
    "train-detector": {"--mix": {HUGE, "2.5"}, "--steps": {HUGE}, "--lr": {HUGE, "2.5"},
                       "--val-every": {HUGE}, "--seed": {"0"}},
    # An empty --K, --depth or --elevation means the option is not given (as it always has).
    "render": {"--K": {""}, "--depth": {""}, "--elevation": {""}, "--photo-prob": {"0"},
               "--real-background-prob": {"0"}},
    "render-classes": {"--elevation": {""}, "--shape-scale": {""}, "--shape-modes": {"0"}},
}  # fmt: skip


def _exit_status(argv) -> int:
    """``main``'s exit status, argparse's refusals (a ``SystemExit`` from the parser) included."""
    try:
        return main(argv)
    except SystemExit as e:
        return e.code


def _hostile_cases():
    for command, (cls, excluded, _) in COMMANDS.items():
        for f in option_fields(cls, excluded):
            flag = flag_of(f)
            if flag in FREE_TEXT or f.metadata.get("action") == "store_false":
                continue
            for value in HOSTILE:
                yield command, flag, f.name, value


@pytest.mark.parametrize("command, flag, name, value", list(_hostile_cases()))
def test_a_hostile_value_is_refused_in_one_line_naming_the_option(built, capsys, command, flag, name, value):
    _, _, required = COMMANDS[command]
    extra = ["--views", "upper"] if (command, flag) == ("render", "--elevation") else []
    code = _exit_status([command, *required, flag, value, *extra])
    err = capsys.readouterr().err
    if value in ACCEPTED[command].get(flag, ()):
        assert code == 0 and err == "", err
    else:
        assert code == 2 and len(err.splitlines()) == 1 and err.startswith("semkp: error:"), err
        assert flag in err or name in err, err


def test_a_bad_value_exits_2_from_the_parser_or_the_config_in_a_subprocess(tmp_path):
    """The console command itself, without the replaced entry points: no traceback."""
    import subprocess

    for argv, words in (
        (["train", "--dataset", "d", "--out", str(tmp_path / "o"), "--steps", "x"], "argument --steps"),
        (["train", "--dataset", "d", "--out", str(tmp_path / "o"), "--mix", "1,2"], "--mix needs 1"),
        (
            ["render", "--out", str(tmp_path / "r"), "--models", "m", "--keypoints", "k", "--depth", "9"],
            "--depth (near:far)",
        ),
    ):
        proc = subprocess.run([sys.executable, "-m", "semkp_rs.cli", *argv], capture_output=True, text=True)
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
        assert len(proc.stderr.splitlines()) == 1 and words in proc.stderr, proc.stderr


def test_building_the_options_imports_no_torch():
    import subprocess

    code = (
        "import sys, semkp_rs.cli as c; c.build_parser(); sys.exit(bool({'torch', 'onnx'} & {*sys.modules}))"
    )
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_the_encoder_block_count_is_the_encoders():
    pytest.importorskip("torch")
    from semkp_rs.training import configs, encoder

    assert configs.ENCODER_BLOCKS == encoder.NUM_BLOCKS
    assert encoder.FROZEN_BLOCKS == configs.FROZEN_BLOCKS


def test_a_field_declared_wrong_is_the_codes_error_at_parser_build():
    from dataclasses import dataclass

    @dataclass
    class Bad:
        shape: tuple = option((1, 2), "a tuple with no parser")

    with pytest.raises(TypeError, match="needs a type, parse or action"):
        add_config_args(argparse.ArgumentParser(), Bad)
    with pytest.raises(TypeError, match="no fields"):
        add_config_args(argparse.ArgumentParser(), Bad, exclude=("nope",))
    with pytest.raises(TypeError, match="unknown option metadata"):
        option(1, "x", colour="red")
    assert set(PARSERS) == {"weights", "range", "intrinsics"}


def test_annotations_are_read_not_evaluated():
    """Under ``from __future__ import annotations`` a field's annotation is a string such as
    ``int | None``, which Python 3.9 cannot evaluate: the option type is read from it."""
    threads = next(f for f in fields(TrainConfig) if f.name == "threads")
    assert threads.type == "int | None"
    args = build_parser().parse_args(["train", "--dataset", "d", "--out", "o", "--threads", "2"])
    assert config_from_args(TrainConfig, args).threads == 2


@pytest.mark.parametrize("seed", [-1, 2**63, 1.5, True])
def test_a_bad_seed_is_refused_before_any_work(tmp_path, seed):
    """The hand-written ``--seed`` of the renderers and the class benchmark is checked by each
    entry point's one rule (:func:`semkp_rs.limits.check_seed`) before anything is read or made."""
    from semkp_rs import InvalidParameterError
    from semkp_rs.errors import RenderError
    from semkp_rs.evaluation import evaluate_classes

    missing = tmp_path / "missing"
    with pytest.raises(RenderError, match="invalid seed"):
        synthesis.write_dataset(tmp_path / "a", missing, missing, 1, SynthesisConfig(), seed=seed)
    with pytest.raises(RenderError, match="invalid seed"):
        class_render_writer.write_class_renders(tmp_path / "b", missing, 1, seed=seed)
    with pytest.raises(InvalidParameterError, match="invalid seed"):
        evaluate_classes(missing, None, missing, tmp_path / "c", seed=seed)
    assert not list(tmp_path.iterdir()), "nothing written"


def test_render_configs_check_themselves_when_made(tmp_path):
    """Both render configs refuse a value no frame can be rendered with when they are made (the
    background shares' sum, which depends on real frames being given, waits for the writer); a
    stored class-render set whose config is such a value is a malformed set."""
    import json

    from semkp_rs.datasets.class_renders import check_class_renders
    from semkp_rs.errors import DatasetError, RenderError

    negative_focal = [[1.0, 0, 0], [0, -1.0, 0], [0, 0, 1]]
    for bad in (dict(width=0), dict(depth_range=(5.0, 1.0)), dict(background_photo_prob=1.5),
                dict(elevation_deg=(float("nan"), 10.0)), dict(K=negative_focal)):  # fmt: skip
        with pytest.raises(RenderError):
            SynthesisConfig(**bad)
    SynthesisConfig(
        real_background_prob=0.6, background_photo_prob=0.6
    )  # sums over 1: fine without real frames
    for bad in (dict(size=0), dict(elevation_deg=(40.0, -10.0)), dict(fill=(0.5, 2.0)), dict(blur_prob=-0.1)):
        with pytest.raises(RenderError):
            ClassRenderConfig(**bad)
    from dataclasses import asdict

    raw = {"format": "semkp-class-renders/1", "seed": 0, "classes": {}, "renders": [],
           "config": {**asdict(ClassRenderConfig()), "jpeg_quality": [98, 70]}}  # fmt: skip
    with pytest.raises(DatasetError, match="malformed.*jpeg_quality"):
        check_class_renders(json.loads(json.dumps(raw)), tmp_path, check_files=False)


#: Commands that build a PoseEstimator: the EstimatorConfig settings each leaves out, its
#: required arguments.
ESTIMATOR_COMMANDS = {
    "predict": ((), ["image.png"]),
    "evaluate": (instances.PER_CALL, ["--dataset", "d", "--out", "o"]),
    "calibrate-score": (instances.PER_CALL, ["--dataset", "d", "--out", "o.onnx"]),
    "demo": (instances.DEMO_FIXED, []),
}


@pytest.mark.parametrize("command", ESTIMATOR_COMMANDS)
def test_every_estimator_setting_is_an_option_of_each_command_that_builds_one(command):
    excluded, required = ESTIMATOR_COMMANDS[command]
    args = _command_parser(command).parse_args(required)
    names = {f.name for f in fields(EstimatorConfig)}
    assert set(excluded) <= names and set(args._config_fields[EstimatorConfig]) == names - set(excluded)
    # Without the options, the estimator is the default one.
    assert config_from_args(EstimatorConfig, args) == EstimatorConfig()
    helps = {}
    for a in _command_parser(command)._actions:
        helps.setdefault(a.dest, a.help)  # the field's own option (an alias such as --no-hypotheses follows)
    for f in fields(EstimatorConfig):
        if f.name not in excluded:
            assert helps[f.name].replace("%%", "%").startswith(f.metadata["help"]), f.name


def test_the_estimator_options_build_the_config_they_spell():
    argv = ["image.png", "--model", "m.onnx", "--keypoints", "k.json", "--detector", "d.onnx",
            "--threads", "3", "--no-robust", "--no-hypotheses", "--second-look", "--method", "epnp",
            "--weighting", "uniform", "--score-threshold", "0.4"]  # fmt: skip
    config = config_from_args(EstimatorConfig, _command_parser("predict").parse_args(argv))
    assert config == EstimatorConfig("m.onnx", "k.json", "d.onnx", 3, False, 0, True, "epnp", "uniform", 0.4)
    config = config_from_args(EstimatorConfig, _command_parser("evaluate").parse_args(
        ["--dataset", "d", "--out", "o", "--hypotheses", "8", "--robust"]))  # fmt: skip
    assert (config.hypotheses, config.robust, config.second_look) == (8, True, False)
    # A job's identity is the settings that decide its results: the threads are not among them.
    assert EstimatorConfig(threads=3).identity() == EstimatorConfig().identity()
    assert "threads" not in EstimatorConfig().identity()


def test_from_config_builds_the_estimator_it_describes():
    from semkp_rs import PoseEstimator

    est = PoseEstimator.from_config(EstimatorConfig(robust=False, hypotheses=5, second_look=True, threads=1))
    assert (est.hypotheses, est.second_look, est.fit_options.robust) == (5, True, False)
    assert est.object_detector is not None  # the shipped network comes with the shipped detector
