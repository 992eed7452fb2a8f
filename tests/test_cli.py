"""Bad command lines and unreadable input end in one line naming what is wrong (exit 2 or 1), no traceback."""

from __future__ import annotations

import subprocess
import sys

import pytest
from absl import flags

from ldc_jax.cli import config_override_error, define_config_file, parse_flags
from tests.conftest import ROOT, SUBPROCESS_ENV, run_python

ENTRY_POINTS = {
    "train.py": ["train.py", "--workdir", "unused"],
    "eval.py": ["eval.py"],
    "experiments": ["-m", "ldc_jax.experiments", "--workdir", "unused"],
    "enhance train": ["-m", "ldc_jax.enhance", "train", "--workdir", "unused"],
}


def one_line_error(args: list[str], status: int = 2, *, only_line: bool = True) -> str:
    """The error line of a command that must fail with ``status`` and no traceback. With
    ``only_line``, nothing else may be on stderr (commands that start JAX may log there first)."""
    proc = run_python(args, timeout=300, check=False)
    assert proc.returncode == status, (proc.returncode, proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr, proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 if only_line else lines, proc.stderr
    return lines[-1]


@pytest.mark.parametrize("entry", ENTRY_POINTS)
@pytest.mark.parametrize("with_config", [False, True], ids=["default config", "--config given"])
def test_a_misspelt_override_names_the_field_and_the_config(entry, with_config):
    args = ENTRY_POINTS[entry]
    config = "configs/enhance_sci.py" if entry == "enhance train" else "configs/tiny.py"
    extra = [f"--config={config}"] if with_config else []
    line = one_line_error([*args, *extra, "--config.optim.lrr=1"])
    assert "no such config field: 'lrr'" in line and 'Did you mean "lr"' in line, line
    assert "--config.optim.lrr" in line
    if with_config:
        assert line.endswith(f"the fields are those of {config}"), line
    else:
        assert "the fields are those of configs/" in line, line  # the entry point's default file


def test_a_missing_config_file_is_named(tmp_path):
    missing = tmp_path / "nope.py"
    line = one_line_error(["train.py", "--workdir", str(tmp_path / "w"), f"--config={missing}"])
    assert line.startswith(f"train.py: error: --config={missing}:") and "No such file" in line, line
    assert not (tmp_path / "w").exists()  # nothing was started


def test_a_config_file_without_get_config_is_named(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("X = 1\n")
    line = one_line_error(["train.py", "--workdir", str(tmp_path / "w"), f"--config={bad}"])
    assert line == f"train.py: error: --config={bad}: the file defines no get_config()"


def test_a_value_of_the_wrong_type_and_a_missing_flag_stay_one_line():
    line = one_line_error(["train.py", "--workdir", "unused", "--config=configs/tiny.py", "--config.train.batch_size=abc"])
    assert "--config.train.batch_size=abc" in line and "invalid literal for int()" in line, line
    line = one_line_error(["train.py", "--config=configs/tiny.py"])
    assert "--workdir" in line, line


@pytest.mark.filterwarnings("ignore:the load_module:DeprecationWarning")  # ml_collections loading the file
def test_a_good_command_line_parses_in_process():
    argv = ["prog", f"--config={ROOT / 'configs/tiny.py'}", "--config.train.batch_size=7", "left"]
    fv = flags.FlagValues()
    define_config_file("config", str(ROOT / "configs/tiny.py"), "config", flag_values=fv, sys_argv=argv)
    rest = parse_flags(argv, fv)
    assert rest == ["prog", "left"]
    assert fv.config.train.batch_size == 7


def test_the_message_unwraps_what_ml_collections_raises():
    inner = KeyError("'trian'\nDid you mean \"train\" instead of \"trian\"?")
    for error in (inner, AttributeError(inner)):
        assert config_override_error(error, ["p", "--config.trian.x=1", "--other"]) == (
            "no such config field: 'trian' Did you mean \"train\" instead of \"trian\"? (overrides given: --config.trian.x)"
        )


def test_entry_points_work_from_another_directory(tmp_path):
    # Without the repository on PYTHONPATH: config files import `configs.*`, and the default
    # config is written relative to the repository root.
    env = {k: v for k, v in SUBPROCESS_ENV.items() if k != "PYTHONPATH"}
    for args, config in (
        (["-m", "ldc_jax.experiments", "--workdir", "w"], "configs/experiments/ablation_cpu.py"),
        (["-m", "ldc_jax.experiments", "--workdir", "w", f"--config={ROOT / 'configs/experiments/iv_vs_baselines_cpu.py'}"],
         "configs/experiments/iv_vs_baselines_cpu.py"),
    ):
        proc = subprocess.run([sys.executable, *args, "--config.optim.lrr=1"], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
        assert proc.stderr.strip().endswith(f"the fields are those of {ROOT / config}"), proc.stderr


def test_predict_names_a_missing_checkpoint_before_compiling(tmp_path):
    import numpy as np

    from ldc_jax.data import image_io

    image_io.write_rgb(tmp_path / "rgb.png", np.zeros((8, 8, 3), np.uint8))
    image_io.write_depth(tmp_path / "sparse.png", np.zeros((8, 8)))
    line = one_line_error(["-m", "ldc_jax.predict", "--checkpoint", str(tmp_path / "nockpt"), "--image",
                           str(tmp_path / "rgb.png"), "--sparse", str(tmp_path / "sparse.png"),
                           "--output", str(tmp_path / "out.png")])
    assert str(tmp_path / "nockpt") in line and "is not an ldc_jax model checkpoint" in line, line
    assert not (tmp_path / "out.png").exists()


@pytest.mark.parametrize("suffix", [".npz", ".pth"])
def test_convert_names_a_damaged_checkpoint(tmp_path, suffix):
    import importlib.util

    if suffix == ".pth" and importlib.util.find_spec("torch") is None:
        pytest.skip("reading .pth needs PyTorch")
    damaged = tmp_path / f"damaged{suffix}"
    damaged.write_bytes(b"\x80\x02 this is not a checkpoint")
    line = one_line_error(["-m", "ldc_jax.convert", "--input", str(damaged), "--output", str(tmp_path / "out")])
    kind = "PyTorch checkpoint" if suffix == ".pth" else ".npz state dict"
    assert line.startswith(f"python -m ldc_jax.convert: error: {damaged}: not a readable {kind}"), line
    assert not (tmp_path / "out").exists()


def test_bad_data_met_after_start_up_is_one_line(tmp_path):
    missing = tmp_path / "no_kitti_here"
    line = one_line_error(["train.py", "--config=configs/tiny.py", f"--workdir={tmp_path / 'w'}", "--config.data.name=kitti",
                           f"--config.data.root={missing}"], status=1, only_line=False)
    assert line == f"train.py: error: {missing}: dataset root folder does not exist", line
    line = one_line_error(["eval.py", "--config=configs/tiny.py", f"--checkpoint={tmp_path / 'nockpt'}"], status=1,
                          only_line=False)
    assert line.startswith(f"eval.py: error: {tmp_path / 'nockpt'} is not an ldc_jax model checkpoint"), line


# The commands that take no config: their own absl flags, parsed by cli.parse_command.
PLAIN_COMMANDS = {
    "python -m ldc_jax.convert": (["-m", "ldc_jax.convert"], "--input"),
    "python -m ldc_jax.predict": (["-m", "ldc_jax.predict"], "--checkpoint"),
    "python -m ldc_jax.enhance run": (["-m", "ldc_jax.enhance", "run"], "--weights"),
    "python -m ldc_jax.enhance compare": (["-m", "ldc_jax.enhance", "compare"], "--method"),
    "python -m ldc_jax.evaluate.predictions": (["-m", "ldc_jax.evaluate.predictions"], "--predictions"),
    "python -m ldc_jax.data.synthetic": (["-m", "ldc_jax.data.synthetic"], "--out"),
    "python -m ldc_jax.data.tfds_builder": (["-m", "ldc_jax.data.tfds_builder"], "--name"),
}


@pytest.mark.parametrize("program", PLAIN_COMMANDS)
def test_plain_commands_name_themselves_in_help_and_in_every_error(program):
    args, required = PLAIN_COMMANDS[program]
    help_text = run_python([*args, "--help"], timeout=120).stdout
    assert help_text.startswith(f"usage: {program} [flags]") and required in help_text, help_text[:300]
    missing = one_line_error(args)  # required flags not given
    assert missing.startswith(f"{program}: error: ") and required in missing, missing
    stray = one_line_error([*args, "stray", "--nosuchflag=1"])
    assert stray.startswith(f"{program}: error: ") and "nosuchflag" in stray, stray


def test_enhance_without_a_command_says_which_there_are():
    line = one_line_error(["-m", "ldc_jax.enhance", "rnu"])
    assert line == "python -m ldc_jax.enhance: error: unknown command 'rnu': give run, train or compare (--help says more)"


def test_a_stray_argument_is_named(tmp_path):
    line = one_line_error(["-m", "ldc_jax.convert", "--input", str(tmp_path / "x.npz"), "--output", str(tmp_path),
                           "model.pth"])
    assert line == "python -m ldc_jax.convert: error: unexpected argument(s): model.pth (--help lists the flags)"
