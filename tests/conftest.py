import os

import numpy as np
import pytest


@pytest.fixture(scope="session", autouse=True)
def _skill_cache_of_the_session(tmp_path_factory):
    """The main job's skill cache in a directory of this test session, never the user's ~/.cache.

    Runs within the session share it (one fit), subprocesses inherit it, and a stale cache
    of the user's can neither hide nor feed a test.
    """
    old = os.environ.get("XDG_CACHE_HOME")
    os.environ["XDG_CACHE_HOME"] = str(tmp_path_factory.mktemp("xdg_cache"))
    yield
    if old is None:
        os.environ.pop("XDG_CACHE_HOME", None)
    else:
        os.environ["XDG_CACHE_HOME"] = old


def s_curve(n=200, duration=2.0):
    """A smooth 2-D stroke (the shape of an S), sampled uniformly."""
    t = np.linspace(0.0, duration, n)
    return t, np.stack([np.sin(2 * t), 0.5 * np.cos(3 * t) + t], axis=1)


def pose_demo(n=150, duration=3.0):
    """A 6-D pose trajectory: a planar arc with a 100 deg turn about a tilted axis."""
    from scipy.spatial.transform import Rotation

    t = np.linspace(0.0, duration, n)
    s = 0.5 - 0.5 * np.cos(np.pi * t / duration)
    pos = np.stack([0.4 + 0.2 * np.sin(np.pi * s), -0.2 + 0.4 * s, 0.8 + 0.1 * np.sin(2 * np.pi * s)], axis=1)
    axis = np.array([0.2, 0.3, 1.0]) / np.linalg.norm([0.2, 0.3, 1.0])
    rot = Rotation.from_euler("x", 150, degrees=True) * Rotation.from_rotvec(np.outer(s * np.deg2rad(100), axis))
    return t, np.concatenate([pos, rot.as_quat()], axis=1)


@pytest.fixture(scope="session")
def s_primitive():
    from drake_lfd.gp import GaussianMovementPrimitive

    t, y = s_curve()
    return t, y, GaussianMovementPrimitive.fit(t, y, seed=0)


@pytest.fixture(scope="session")
def s_primitive_se():
    from drake_lfd.gp import GaussianMovementPrimitive

    t, y = s_curve()
    return t, y, GaussianMovementPrimitive.fit(t, y, seed=0, kernel="se")


@pytest.fixture(scope="session")
def pose_primitive():
    from drake_lfd.gp import PosePrimitive

    t, p = pose_demo()
    return t, p, PosePrimitive.fit(t, p, seed=0)
