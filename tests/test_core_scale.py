"""Hostile rigs in the core (issue 19 classes 3-4): memory and work that stay linear in the joint count.

Behaviour, not timings: the size of the metric's internal reach table, and the peak memory a 4,000-sibling rig's
reduction adds, measured with getrusage in a subprocess, against the size of the (J, J) table it used to hold."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from kfusd.kinematics import subtrees
from kfusd.metric import ErrorMeter
from kfusd.model import Clip, Joint, Kind, Skeleton, Track
from kfusd.reduce.groups import Group, batches

ROOT = Path(__file__).resolve().parents[1]

SIBLINGS = """
import json, resource, sys
import numpy as np
from kfusd.model import Clip, Joint, Kind, Skeleton, Track
from kfusd.reduce import reduce_bounded
J = int(sys.argv[1])
skel = Skeleton([Joint("root", -1)] + [Joint(f"j{i}", 0, np.array([0.0, 0.1, 0.0])) for i in range(J - 1)])
times = np.arange(6) / 30.0
tracks = []
for j in range(1, J):
    a = 0.2 * np.sin(times * 3 + j)
    q = np.stack([np.zeros(6), np.zeros(6), np.sin(a / 2), np.cos(a / 2)], 1)
    tracks.append(Track(f"r{j}", j, Kind.ROTATION, times, q))
clip = Clip("c", skel, tracks)
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
result = reduce_bounded(clip)
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"kib": after - before, "within": bool(result.error.position_max_m <= 1e-3)}))
"""


def _siblings(n: int) -> Clip:
    skel = Skeleton([Joint("root", -1)] + [Joint(f"j{i}", 0, np.array([0.0, 0.1, 0.0])) for i in range(n - 1)])
    times = np.arange(4) / 30.0
    q = np.tile([0.0, 0.0, 0.0, 1.0], (4, 1))
    return Clip("c", skel, [Track(f"r{j}", j, Kind.ROTATION, times, q) for j in range(1, n)])


def test_reach_table_is_stored_per_subtree_not_joint_by_joint() -> None:
    clip = _siblings(3000)
    meter = ErrorMeter(clip)
    table = meter.pair_reach_m
    assert [len(p) for p in table] == [len(s) for s in subtrees(clip.skeleton.parents)]
    assert sum(p.size for p in table) == 2 * 3000 - 1  # the root's subtree, then each sibling alone
    assert meter.reach_m().shape == (3000,)


def test_batches_of_many_grids_keep_first_seen_order() -> None:
    t = [np.arange(3) + k for k in range(4)]

    def group(k: int) -> Group:
        return Group(f"g{k}", [], t[k % 2], np.arange(6.0), np.zeros(3, dtype=np.int64), 1)

    assert batches([group(k) for k in range(4)]) == [[0, 2], [1, 3]]


def test_peak_memory_of_a_4000_sibling_rig_stays_far_below_a_joint_by_joint_table() -> None:
    joints = 4000
    proc = subprocess.run(
        [sys.executable, "-c", SIBLINGS, str(joints)], capture_output=True, text=True, timeout=600, cwd=ROOT
    )
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["within"]
    dense_kib = joints * joints * 8 // 1024  # one float64 (J, J) table: 125 MiB at 4,000 joints
    assert got["kib"] < dense_kib  # measured: 51 MiB now, 172 MiB with the (J, J) table of abb0e7d
