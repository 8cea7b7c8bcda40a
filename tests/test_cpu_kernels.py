"""parkpilot pins numpy's CPU kernels before numpy loads (parkpilot/cpu_kernels.py), so that a recording
made on an AVX2 machine replays with 0 differences on an AVX-512 one (tests/test_process_replay.py is the
behaviour this protects; these are the seams)."""
from __future__ import annotations

import json
import os
import subprocess
import sys

from parkpilot.cpu_kernels import VARIABLES, pins
from parkpilot.workers import worker_env

BOTH = {"OPENBLAS_CORETYPE": "Haswell", "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR"}


def test_pins_follow_the_cpu():
    assert pins({"avx2", "fma", "avx512f"}, "x86_64") == BOTH
    assert pins({"avx2", "fma"}, "x86_64") == {"OPENBLAS_CORETYPE": "Haswell"}
    assert pins({"sse2", "avx"}, "x86_64") == {}                     # no AVX2: the Haswell kernels would not run
    assert pins({"avx2", "fma", "avx512f"}, "aarch64") == {}


PROBE = """
import json, os
import parkpilot, numpy
from numpy._core._multiarray_umath import __cpu_features__ as f
print(json.dumps({"env": {v: os.environ.get(v) for v in %r}, "x86_v4": f.get("X86_V4", False)}))
""" % (VARIABLES,)


def _probe(**env):
    clean = {k: v for k, v in os.environ.items() if k not in VARIABLES}
    out = subprocess.run([sys.executable, "-c", PROBE], env={**clean, **env}, capture_output=True, text=True,
                         check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def test_importing_parkpilot_pins_this_machines_kernels_before_numpy_loads():
    got = _probe()
    expected = pins()
    assert {k: v for k, v in got["env"].items() if v is not None} == expected
    if "NPY_DISABLE_CPU_FEATURES" in expected:
        assert got["x86_v4"] is False                                  # numpy saw the pin: it loaded after it


def test_a_value_the_user_set_is_kept_and_reaches_ray_workers(monkeypatch):
    assert _probe(OPENBLAS_CORETYPE="Zen")["env"]["OPENBLAS_CORETYPE"] == "Zen"
    monkeypatch.setenv("OPENBLAS_CORETYPE", "Zen")
    monkeypatch.delenv("NPY_DISABLE_CPU_FEATURES", raising=False)
    env = worker_env()
    assert env["OPENBLAS_CORETYPE"] == "Zen" and "NPY_DISABLE_CPU_FEATURES" not in env
