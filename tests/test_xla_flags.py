"""The XLA:CPU small-while-loop threshold lumiojax sets at import (`lumiojax._xla_flags`).

XLA reads ``XLA_FLAGS`` once per process, so the import-time behaviour is checked in fresh
interpreters with a controlled environment; the flag-string logic is checked directly.
"""

import os
import subprocess
import sys
import textwrap

import pytest

from lumiojax import _xla_flags as xf

FLAG = f"--xla_backend_extra_options={xf.OPTION}={xf.THRESHOLD}"


def _run(code: str, **env_changes) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", xf.OPT_OUT)}
    env["JAX_PLATFORMS"] = "cpu"
    env.update({k: v for k, v in env_changes.items() if v is not None})
    r = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    return r


def test_merged_flags():
    assert xf.merged_flags("") == FLAG
    # Other flags are kept.
    assert xf.merged_flags("--xla_force_host_platform_device_count=2") == (
        "--xla_force_host_platform_device_count=2 " + FLAG
    )
    # An existing backend-options entry is extended, not replaced by a second one.
    assert xf.merged_flags("--xla_backend_extra_options=foo=1 --bar") == (
        f"--xla_backend_extra_options=foo=1,{xf.OPTION}={xf.THRESHOLD} --bar"
    )
    # The user's own setting wins.
    assert xf.merged_flags(f"--xla_backend_extra_options={xf.OPTION}=0") is None


def test_parse_version():
    assert xf.parse_version("0.10.2") == (0, 10, 2)
    assert xf.parse_version("0.7.0rc1") == (0, 7, 0)
    assert xf.parse_version("1.2.dev3") == (1, 2)
    assert xf.parse_version("0.6.2") < xf.FIRST_JAXLIB <= xf.parse_version("0.7.0")


# A diffrax-sized loop: 40 numbers carried through 100 iterations, 2 KB moved per iteration
# (above jaxlib's default threshold). Hoisted, the compiled program wraps the loop in a call
# tagged xla_cpu_small_call; at the default threshold it does not.
_PROBE = """
    import os, jax, jax.numpy as jnp
    import lumiojax
    def f(x):
        return jax.lax.fori_loop(0, 100, lambda i, y: jnp.sin(y) @ jnp.eye(40) + y, x)
    text = jax.jit(f).lower(jnp.ones(40)).compile().as_text()
    print("FLAGS", os.environ.get("XLA_FLAGS", ""))
    print("HOISTED", "xla_cpu_small_call" in text)
"""


def test_import_sets_the_threshold_and_xla_uses_it():
    out = _run(_PROBE).stdout
    assert f"FLAGS {FLAG}" in out
    assert "HOISTED True" in out


def test_user_setting_and_opt_out_are_respected():
    own = f"--xla_backend_extra_options={xf.OPTION}=0"
    out = _run(_PROBE, XLA_FLAGS=own).stdout
    assert f"FLAGS {own}\n" in out and "HOISTED False" in out
    out = _run(_PROBE, **{xf.OPT_OUT: "1"}).stdout
    assert "FLAGS \n" in out and "HOISTED False" in out


def test_warns_when_a_computation_already_ran():
    r = _run("""
        import warnings, jax.numpy as jnp
        jnp.zeros(3).block_until_ready()   # starts the CPU backend: XLA_FLAGS already read
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            import lumiojax
        msgs = [str(x.message) for x in w if issubclass(x.category, RuntimeWarning)]
        assert len(msgs) == 1 and "will not take effect" in msgs[0], msgs
        print("OK")
    """)
    assert "OK" in r.stdout


@pytest.mark.parametrize("order", ["jax first, no computation", "lumiojax first"])
def test_no_warning_before_any_computation(order):
    first = "import jax, jax.numpy as jnp\n" if order.startswith("jax") else ""
    r = _run(f"""
        import warnings
        {first}
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            import lumiojax
        assert not [x for x in w if issubclass(x.category, RuntimeWarning)], w
        print("OK")
    """)
    assert "OK" in r.stdout
