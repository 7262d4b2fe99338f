"""lumiojax.compilation_cache: the folder it picks, its error paths, and that a second process
reads the occultation search's compiled stages back from it (counted by JAX's own
monitoring events, in two fresh processes)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from lumiojax import compilation_cache as cc


def test_default_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv(cc.ENV_DIR, str(tmp_path / "mine"))
    assert cc.default_cache_dir() == tmp_path / "mine"
    monkeypatch.delenv(cc.ENV_DIR)
    if sys.platform.startswith("linux"):
        monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
        assert cc.default_cache_dir() == tmp_path / "xdg" / "lumiojax" / "jax"
        monkeypatch.delenv("XDG_CACHE_HOME")
        assert cc.default_cache_dir() == Path.home() / ".cache" / "lumiojax" / "jax"


def test_turned_off_and_unusable_folders(monkeypatch, tmp_path):
    monkeypatch.setenv(cc.ENV_OFF, "1")
    assert cc.enable(tmp_path / "never") is None
    assert not (tmp_path / "never").exists()
    monkeypatch.delenv(cc.ENV_OFF)
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    msg = "cannot use .* as the compilation cache.*LUMIOJAX_NO_CACHE"
    with pytest.raises(ValueError, match=msg):
        cc.enable(blocker / "cache")


_CHILD = textwrap.dedent(
    """
    import json, sys, time
    from lumiojax import compilation_cache
    compilation_cache.enable(sys.argv[1])
    import jax, jax.numpy as jnp
    hits = []
    jax.monitoring.register_event_listener(
        lambda name, **kw: hits.append(name) if name.endswith("cache_hits") else None)
    from lumiojax import occultation as occ
    from lumiojax.dynamics import Dynamics
    from lumiojax.ephemeris import Ephemeris
    from lumiojax.propagation import propagate
    from lumiojax.stars import load_catalog
    from lumiojax.time import tdb
    eph = Ephemeris.default()
    t0 = tdb("2028-01-01T00:00:00"); t1 = t0 + 86400.0
    ms = eph.state("moon", t0, "earth")
    y0 = (1.0 + 61350.0 / jnp.linalg.norm(ms[:3])) * ms
    traj = propagate(Dynamics(eph, relativity=False), y0, t0, t1)
    jax.block_until_ready(traj.state(t0))
    before = len(hits)
    ev = occ.find_events(traj, load_catalog(6.0), eph, t0, t1)
    jax.block_until_ready(ev.t)
    print(json.dumps(dict(hits=len(hits) - before, count=int(ev.count),
                          t=[float(x) for x in ev.to_numpy()["t"]])))
    """
)


@pytest.mark.slow  # two fresh processes (~15 s each on 2 cores)
def test_a_second_process_reads_the_search_stages_from_the_cache(tmp_path):
    env = dict(os.environ)
    env.pop(cc.ENV_OFF, None)
    script = tmp_path / "child.py"
    script.write_text(_CHILD)
    folder = tmp_path / "cache"

    def run():
        out = subprocess.run([sys.executable, str(script), str(folder)], env=env, check=True,
                             capture_output=True, text=True, timeout=600)  # fmt: skip
        return json.loads(out.stdout.strip().splitlines()[-1])

    first = run()
    entries = [p for p in folder.iterdir() if not p.name.startswith(".")]
    second = run()
    print(f"\nfirst process: {first['hits']} cache hits in find_events, {len(entries)} entries "
          f"written; second process: {second['hits']} hits; {first['count']} events")
    assert first["hits"] == 0 and len(entries) >= 4
    # The four stages (speed scan, screen, subdivision, refinement) come from the cache.
    assert second["hits"] >= 4
    assert second["t"] == first["t"] and first["count"] > 0
