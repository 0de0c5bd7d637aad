"""Members on different computers agree: what every member computes from the team's tables
and messages (G*, TOT*, the functions it is computed from) has the same bits whatever code
numpy picks for the CPU it runs on.

numpy dispatches some of its functions at run time: on a CPU with AVX-512, ``power``, ``exp``,
``log``, ``sin`` and others on arrays take SIMD code (SVML) whose results differ in the last
bit from the C library's, which numpy takes elsewhere. The team agrees on digests of the
results, so a member with AVX-512 and one without would never agree if such a function lay on
that path. ``NPY_DISABLE_CPU_FEATURES`` turns the dispatch off: the same computation is run in
two processes, one with numpy's AVX-512 code and one without, and their results are compared
bit for bit. (On a CPU without AVX-512 both processes would take the same code, and the test
could not fail: it is skipped.)
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from tests.conftest import ROOT, load_tool

# The consensus path, from plain inputs: random teams whose members' TOT ranges often miss
# each other's (the adaptive k, then loiter orbits), and G* of random tables on a 20 x 30
# mission. Prints the digest of every result and how many teams loitered.
_CHILD = r"""
import json, sys
import numpy as np
from companion.comms.messages import canonical, digest_of
from companion.epoch.pipeline import CostTable, compute_assignment
from companion.intercept.adaptive import plan_team
from companion.intercept.team import NoCommonTOT
from companion.mission import load_mission

args = json.loads(sys.argv[1])
rng = np.random.default_rng(args["seed"])
results, loitered = [], 0
for _ in range(args["teams"]):
    n = int(rng.integers(2, 6))
    members = [f"uav{i}" for i in range(n)]
    base = rng.uniform(5000.0, 60000.0, n)  # far apart: the short ones wait
    data = {m: (np.sort(b * rng.uniform(1.0, 1.3, 20)), rng.uniform(0.0, 9000.0, 20))
            for m, b in zip(members, base)}
    v_min = float(rng.uniform(60.0, 100.0))
    lim = {"speed_min_mps": v_min, "speed_max_mps": v_min * float(rng.uniform(1.2, 1.8)),
           "speed_nom_mps": v_min * 1.1, "orbit_time_s": float(rng.uniform(30.0, 90.0)),
           "orbit_threat_per_m": float(rng.uniform(0.0, 1e-3))}
    try:
        tot, k_used, functions = plan_team(
            members, lambda m, k: (data[m][0][:k], data[m][1][:k]), lambda m: lim,
            kappa=float(rng.choice([0.25, 0.5, 1.0])), k=3, k_max=20, max_orbits=4,
            max_delay_s=2000.0,
        )
    except NoCommonTOT as exc:
        results.append(["none", str(exc)])
        continue
    loitered += any(c.orbits for c in tot.choices.values())
    results.append([tot, k_used, {m: f.segments for m, f in functions.items()}])
mission = load_mission(args["mission"])
uavs, targets = [u.id for u in mission.uavs], [t.id for t in mission.targets]
for _ in range(args["epochs"]):
    tables = {
        u: CostTable(uav=u, t_propose_s=0.0, targets=targets,
                     median_length_m=rng.uniform(5000.0, 90000.0, len(targets)).tolist(),
                     median_threat=rng.uniform(0.0, 50000.0, len(targets)).tolist(),
                     visited=[])
        for u in uavs
    }
    results.append(compute_assignment(mission, tables).assigned)
print(json.dumps({"digest": digest_of(results), "loitered": loitered,
                  "bytes": len(canonical(results))}))
"""


def _avx512_features() -> list[str]:
    """numpy's dispatch targets of AVX-512 that this CPU has (empty: none)."""
    umath = np._core._multiarray_umath
    return [f for f in umath.__cpu_dispatch__
            if ("AVX512" in f or f == "X86_V4") and umath.__cpu_features__.get(f)]


def _run(args: dict[str, object], disable: list[str]) -> dict[str, object]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("NPY_DISABLE_CPU_FEATURES", None)
    if disable:
        env["NPY_DISABLE_CPU_FEATURES"] = " ".join(disable)
    out = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(args)], env=env, cwd=ROOT,
                         capture_output=True, text=True, timeout=300, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_tot_and_assignment_are_the_same_bits_with_and_without_avx512(tmp_path):
    """What a member with AVX-512 computes from the team's inputs is what one without it
    does: every TOT*, choice and coordination function (the loiter variants' chords among
    them) and every G*."""
    features = _avx512_features()
    if not features:
        pytest.skip("this CPU has no AVX-512: numpy takes the same code in both processes")
    mission = tmp_path / "team20.toml"
    mission.write_text(load_tool("tools/random_mission.py").random_mission_toml(
        seed=2003, uavs=20, targets=30, threats=30, popups=2, name="team20"))
    args = {"seed": 7, "teams": 150, "epochs": 4, "mission": str(mission)}
    with_simd, without = _run(args, []), _run(args, features)
    assert with_simd["loitered"] >= 20  # the loiter variants were built, and chosen
    assert with_simd["bytes"] == without["bytes"]
    assert with_simd["digest"] == without["digest"]
