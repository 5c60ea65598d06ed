"""The compiled kernel's contract: numba only in the simulator, a loud error without it, and its
pieces equal to the reference path's (the flights themselves: tests/plant/test_batch_sim.py)."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from sitl_mock.world import kernel as K
from sitl_mock.world import kernel_fns
from sitl_mock.world.fast import World
from sitl_mock.world.loop_settings import LoopSettings
from sitl_mock.world.offline import SimOptions
from sitl_mock.world.plant import RigidBodyPlant
from sitl_mock.world.px4_like import attitude_p
from sitl_mock.world.scenario import load_scenario


def _loaded(code: str) -> str:
    out = subprocess.run([sys.executable, "-c", code + "\nprint('numba' in sys.modules)"], capture_output=True,
                         text=True, check=True)
    return out.stdout.strip()


def test_the_daemon_and_the_control_math_never_import_numba():
    assert _loaded("import sys, companion.daemon.app, companion.control.cascade, companion.daemon.loop") == "False"
    assert _loaded("import sys, sitl_mock.world.offline, sitl_mock.vehicle") == "False"  # the mock flies Python


def test_without_numba_the_compiled_path_names_the_pip_command():
    """Asked for by name it raises; by default the Python path flies and says so on stderr."""
    code = ("import sys; sys.modules['numba'] = None\n"
            "from sitl_mock.world import offline\n"
            "o = offline.SimOptions(controller='neural-fxsmc', inner='px4', duration_s=0.1)\n"
            "print(offline.run('hover', o).backend)\n"
            "try:\n    offline.run('hover', offline.SimOptions(**{**o.__dict__, 'backend': 'numba'}))\n"
            "except ImportError as e:\n    print(e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    said, raised = out.stdout.splitlines()[0], "\n".join(out.stdout.splitlines()[1:])
    assert said == "python", out.stdout
    assert "numba" in out.stderr and "pip install" in out.stderr and "Python path" in out.stderr, out.stderr
    assert "numba" in raised and "pip install" in raised and "[sim]" in raised, out.stdout


def test_attitude_p_compiled_equals_python_including_opposite_tilts():
    """One source (px4_like.attitude_p), run by CPython (the reference path, the mock) and by numba
    (the kernel): the same floats, also in the opposite-tilt branch and with the yaw feed-forward."""
    assert kernel_fns.attitude_p.py_func is attitude_p
    rng = np.random.default_rng(7)
    p, lim, yaw_w = (6.5, 6.5, 7.0), (3.8, 3.8, 3.5), 0.4
    cases = [rng.normal(size=(2, 4)) for _ in range(300)]
    cases.append(np.array([[1.0, 0, 0, 0], [0.0, 1.0, 0, 0]]))  # upside-down target: the opposite-tilt branch
    cases.append(np.array([[0.0, 0, 1.0, 0], [1.0, 0.0, 0, 0]]))
    for k, (q, qd) in enumerate(cases):
        q = q / np.linalg.norm(q)
        ff = 0.3 if k % 2 else 0.0
        ref = attitude_p(*q.tolist(), *qd.tolist(), *p, yaw_w, *lim, ff)
        got = kernel_fns.attitude_p(*q, *qd, *p, yaw_w, *lim, ff)
        assert np.max(np.abs(np.array(ref) - np.array(got))) < 1e-12


def test_plant_step_lands_like_the_reference():
    """Descending onto the floor with the thrust cut, then held: touchdown, contact, rest."""
    sc = load_scenario("hover_payload")
    w = World(K, [sc], [LoopSettings.from_scenario(sc)], [None], sc.dt_s, 10, 5, 1, 5, SimOptions())
    ref = RigidBodyPlant(sc.plant)
    ref.set_state((0.1, -0.2, 0.05), (0.3, 0.0, -1.2), (math.cos(0.1), math.sin(0.1), 0.0, 0.0), (0.2, -0.1, 0.3))
    w.F[0, K.X:K.X + 13] = ref._x
    w.S[0, K.ONG] = 0
    landed = None
    for k in range(200):
        th, tq = (2.0 if k < 100 else 30.0), (0.01, -0.02, 0.005)
        ref.step(th, tq)
        K._plant_step.py_func(w.F, w.S, w.P, w.PL, w.GT, 0, th, *tq, sc.dt_s, False)
        assert np.max(np.abs(np.array(ref._x) - w.F[0, K.X:K.X + 13])) < 1e-12, k
        assert bool(w.S[0, K.ONG]) == ref.on_ground, k
        landed = landed if landed is not None or not ref.on_ground else k
    assert landed is not None and w.F[0, K.TD] == pytest.approx(ref.last_touchdown_speed_m_s, abs=1e-12)
    assert not ref.on_ground  # 30 N lifts the 2.3 kg vehicle off again


def test_a_changed_source_drops_the_kernels_numba_cache(tmp_path, monkeypatch):
    """numba checks a cached function against its own file only; the stamp covers plant.py too."""
    from sitl_mock.world import kernel_jit

    for f in kernel_jit.SOURCES:
        (tmp_path / f).write_bytes((kernel_jit._HERE / f).read_bytes())
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    monkeypatch.setattr(kernel_jit, "_HERE", tmp_path)
    kernel_jit._drop_stale_cache()  # stamps the current sources
    files = [cache / "kernel.segment-1.py311.nbi", cache / "plant.rigid_deriv-1.py311.1.nbc", cache / "other.nbi"]
    for f in files:
        f.write_text("x")
    kernel_jit._drop_stale_cache()
    assert all(f.exists() for f in files)  # unchanged sources: the cache is kept
    (tmp_path / "plant.py").write_text((tmp_path / "plant.py").read_text() + "\n# edited\n")
    kernel_jit._drop_stale_cache()
    assert [f.exists() for f in files] == [False, False, True]
