"""``train.compiler_options``: the parser, and that the options reach the train step's compiler."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import pytest

from configs import tiny
from ldc_jax.train import run as train_lib
from ldc_jax.train.compiler import parse_compiler_options, resolve_compiler_options


def test_parse_compiler_options_types_and_blanks():
    assert parse_compiler_options("") == {}
    assert parse_compiler_options(" , ") == {}
    parsed = parse_compiler_options(
        "xla_cpu_scheduler_type=CPU_SCHEDULER_TYPE_MEMORY_OPTIMIZED, xla_cpu_enable_fast_math=False,"
        "xla_cpu_parallel_codegen_split_count=-3"
    )
    assert parsed == {
        "xla_cpu_scheduler_type": "CPU_SCHEDULER_TYPE_MEMORY_OPTIMIZED",
        "xla_cpu_enable_fast_math": False,
        "xla_cpu_parallel_codegen_split_count": -3,
    }
    assert type(parsed["xla_cpu_enable_fast_math"]) is bool
    assert parse_compiler_options("xla_cpu_experimental_ynn_fusion_type=") == {"xla_cpu_experimental_ynn_fusion_type": ""}


@pytest.mark.parametrize(
    "text, message",
    [
        ("xla_cpu_ftz", "not name=value"),
        ("=true", "not an XLA option name"),
        ("cpu_ftz=true", "not an XLA option name"),
        ("xla_cpu_ftz=true,xla_cpu_ftz=false", "given twice"),
    ],
)
def test_parse_compiler_options_errors_quote_the_entry(text, message):
    with pytest.raises(ValueError, match=message):
        parse_compiler_options(text)


def test_auto_stands_for_the_backends_defaults_and_later_entries_override_it():
    ynn_off = {"xla_cpu_experimental_ynn_fusion_type": ""}
    assert resolve_compiler_options("auto", "cpu") == ynn_off
    assert resolve_compiler_options("auto", "gpu") == {}
    assert resolve_compiler_options("", "cpu") == {}  # no auto: nothing but what is named
    assert resolve_compiler_options("xla_cpu_enable_fast_math=false", "cpu") == {"xla_cpu_enable_fast_math": False}
    fast_math = {"xla_cpu_enable_fast_math": True}
    assert resolve_compiler_options(" auto , xla_cpu_enable_fast_math=true", "cpu") == {**ynn_off, **fast_math}
    assert resolve_compiler_options("auto,xla_cpu_experimental_ynn_fusion_type=ynn_fusion_type_elementwise", "cpu") == {
        "xla_cpu_experimental_ynn_fusion_type": "ynn_fusion_type_elementwise"}
    with pytest.raises(ValueError, match="'auto' is given twice"):
        resolve_compiler_options("auto,auto", "cpu")
    with pytest.raises(ValueError, match="'xla_cpu_ftz' is given twice"):
        resolve_compiler_options("xla_cpu_ftz=true,auto,xla_cpu_ftz=false", "cpu")
    with pytest.raises(ValueError, match="not name=value"):
        parse_compiler_options("auto")  # only the resolver knows it


def test_the_default_config_gives_the_train_step_the_backends_defaults(monkeypatch):
    seen = {}
    real = train_lib.make_parallel_step

    def spy(*args, compiler_options=None, **kwargs):
        seen["options"] = compiler_options
        return real(*args, compiler_options=compiler_options, **kwargs)

    monkeypatch.setattr(train_lib, "make_parallel_step", spy)
    config = tiny.get_config()
    assert config.train.compiler_options == "auto"
    train_lib.build(config)
    assert seen["options"] == (resolve_compiler_options("auto", jax.default_backend()) or None)
    if jax.default_backend() == "cpu":
        assert seen["options"] == {"xla_cpu_experimental_ynn_fusion_type": ""}
    config.train.compiler_options = ""
    train_lib.build(config)
    assert seen["options"] is None


def _abstract_step_args(config, run):
    state = jax.eval_shape(lambda: train_lib.initial_state(config, run))
    n, h, w = config.train.batch_size, config.data.crop_height, config.data.crop_width
    batch = {k: jax.ShapeDtypeStruct((n, h, w, c), jnp.float32) for k, c in (("rgb", 3), ("gray", 1), ("sparse", 1), ("gt", 1))}
    return state, batch, jax.ShapeDtypeStruct((2,), jnp.uint32)


def test_compiler_options_reach_the_train_step():
    # XLA refuses an option it does not know when the step compiles: the
    # string got through to jax.jit. (Compilation stops before any work.)
    config = tiny.get_config()
    config.train.compiler_options = "xla_cpu_no_such_option_for_ldc_jax=1"
    run = train_lib.build(config)
    lowered = run.step.lower(*_abstract_step_args(config, run))
    with pytest.raises(Exception, match="xla_cpu_no_such_option_for_ldc_jax"):
        lowered.compile()


def test_an_empty_value_turns_ynnpack_fusions_off():
    # The list-valued option, cleared, reaches XLA: the IAICD program compiles without
    # YNNPACK fusions and with fewer temporaries (they take materialised inputs).
    from ldc_jax import ops

    x = jax.ShapeDtypeStruct((1, 64, 128, 32), jnp.float32)
    w = jax.ShapeDtypeStruct((3, 3, 32, 32), jnp.float32)
    f = lambda x, w: ops.iaicd(x, w, jnp.full((1, 9), 1 / 9), 0.5, centre_on="output")
    default = jax.jit(f).lower(x, w).compile()
    if "__ynn_fusion" not in default.as_text():
        pytest.skip("this jaxlib makes no YNNPACK fusions here: nothing to turn off")
    off = jax.jit(f, compiler_options=parse_compiler_options("xla_cpu_experimental_ynn_fusion_type=")).lower(x, w).compile()
    assert "__ynn_fusion" not in off.as_text()
    assert off.memory_analysis().temp_size_in_bytes < default.memory_analysis().temp_size_in_bytes
