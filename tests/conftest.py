import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("MUJOCO_GL", "egl")

import json  # noqa: E402
import warnings  # noqa: E402

import h5py  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

# IMLE_TEST_THREADS=1 leaves a core to a training running beside the tests.
torch.set_num_threads(int(os.environ.get("IMLE_TEST_THREADS", "2")))
warnings.filterwarnings("ignore", message=".*symmetric and normalized.*")
warnings.filterwarnings("ignore", message=".*render_mode.*human.*")


from imle_gym.demos.shipped import shipped_demos  # noqa: E402

SHIPPED_PUSHT = shipped_demos("pusht")


def wait_until(condition, timeout: float = 30.0, poll: float = 0.01) -> bool:
    """Wait for ``condition()`` to hold (an event in another thread or process) instead
    of sleeping a fixed time; returns whether it held before ``timeout`` seconds."""
    import time

    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(poll)
    return True


@pytest.fixture(scope="session", autouse=True)
def sb3_logs_in_test_tmp(tmp_path_factory):
    """Plain-SB3 ``learn()`` calls (tests, docs examples) without a logger of their own
    make an empty ``SB3-<time>`` folder each in the system's temp dir; SB3 puts them in
    ``SB3_LOGDIR`` instead, here pytest's temp dir, which pytest prunes itself."""
    os.environ.setdefault("SB3_LOGDIR", str(tmp_path_factory.mktemp("sb3_logs")))


@pytest.fixture
def robot_servers():
    """``start(driver, token, lockstep=True, **kwargs)``: a RobotServer on a free
    loopback port in a thread; every one started is stopped after the test."""
    from imle_gym.real import RobotServer

    servers = []

    def start(driver, token, lockstep=True, **kwargs):
        server = RobotServer(driver, bind="127.0.0.1:0", token=token, lockstep=lockstep,
                             **kwargs)
        server.start_thread()
        servers.append(server)
        return server

    yield start
    for server in servers:
        server.stop()


class FakeClock:
    """A ``time.perf_counter`` that moves on ``tick`` seconds at every read, and by
    ``sleep(seconds)`` at once: a time budget then ends after the same steps on an idle
    machine and on one shared with a training run."""

    def __init__(self, tick: float) -> None:
        self.now, self.tick = 0.0, tick

    def __call__(self) -> float:
        self.now += self.tick
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += seconds


@pytest.fixture
def fake_clock(monkeypatch):
    """``time.perf_counter`` replaced by a :class:`FakeClock` (tick 0.01 s; set ``tick``
    in the test) for the test's length, so budgets in minutes do not depend on the CPU."""
    import time

    clock = FakeClock(tick=0.01)
    monkeypatch.setattr(time, "perf_counter", clock)
    return clock


@pytest.fixture(scope="session")
def pusht_demos():
    from imle_gym import demos

    return demos.load(SHIPPED_PUSHT)


@pytest.fixture(scope="session")
def five_demos(tmp_path_factory):
    """Five of the shipped Push-T demos in a file of their own, for quick CLI trainings."""
    from imle_gym import demos

    path = tmp_path_factory.mktemp("demos") / "five.hdf5"
    ds = demos.load(SHIPPED_PUSHT).subset(5, seed=0)
    demos.save(path, list(ds.episodes), ds.env_id, ds.env_kwargs)
    return path


# -- helpers shared by test modules ----------------------------------------------------
def toy_modes(n=20, minority=4, seed=0):
    """1-D conditional toy: a = 1 + 0.3 o (80% of demos) or a = -1 + 0.3 o (20%)."""
    from imle_agents.bench.toy import toy_modes as make

    return make(n, minority, seed)


# A controller block exactly as robomimic's published files (robosuite <= 1.4) store it.
OLD_CONTROLLER_JSON = """{"type": "OSC_POSE", "input_max": 1, "input_min": -1,
 "output_max": [0.05, 0.05, 0.05, 0.5, 0.5, 0.5],
 "output_min": [-0.05, -0.05, -0.05, -0.5, -0.5, -0.5], "kp": 150, "damping": 1,
 "impedance_mode": "fixed", "kp_limits": [0, 300], "damping_limits": [0, 10],
 "position_limits": null, "orientation_limits": null, "uncouple_pos_ori": true,
 "control_delta": true, "interpolation": null, "ramp_ratio": 0.2}"""


def write_robomimic_lift(path, n_demos=12, images=False):
    """A small file in robomimic's documented layout, written with h5py directly."""
    rng = np.random.default_rng(0)
    env_args = {"env_name": "Lift", "type": 1, "env_version": "1.4.1", "env_kwargs": {
        "has_renderer": False, "has_offscreen_renderer": False, "ignore_done": True,
        "use_object_obs": True, "use_camera_obs": False, "control_freq": 20,
        "controller_configs": json.loads(OLD_CONTROLLER_JSON), "robots": ["Panda"],
        "camera_depths": False, "camera_heights": 84, "camera_widths": 84,
        "reward_shaping": False}}
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps(env_args)
        total = 0
        for i in range(n_demos):
            n = 20 + i
            g = data.create_group(f"demo_{i}")
            g.attrs["num_samples"] = n
            g.attrs["model_file"] = "<mujoco model='base'></mujoco>"
            g.create_dataset("actions", data=rng.uniform(-1, 1, (n, 7)))
            g.create_dataset("rewards", data=np.r_[np.zeros(n - 1), 1.0])
            g.create_dataset("dones", data=np.r_[np.zeros(n - 1), 1].astype(np.int64))
            g.create_dataset("states", data=rng.normal(size=(n, 32)))
            obs = g.create_group("obs")
            obs.create_dataset("robot0_eef_pos", data=np.full((n, 3), float(i)))
            obs.create_dataset("robot0_eef_quat", data=rng.normal(size=(n, 4)))
            obs.create_dataset("robot0_gripper_qpos", data=rng.normal(size=(n, 2)))
            obs.create_dataset("object", data=rng.normal(size=(n, 10)))
            obs.create_dataset("robot0_joint_pos", data=rng.normal(size=(n, 7)))
            if images:
                obs.create_dataset("agentview_image",
                                   data=rng.integers(0, 255, (n, 84, 84, 3), dtype=np.uint8))
            total += n
        data.attrs["total"] = total
        names = [f"demo_{i}" for i in range(n_demos)]
        f.create_dataset("mask/train", data=np.array(names[:-2], dtype="S"))
        f.create_dataset("mask/valid", data=np.array(names[-2:], dtype="S"))
    return path


# -- CI: a test that skips because a package is missing is a failure -------------------
#: Packages this venv may lack on purpose, comma-separated (CI's main venv: robosuite,
#: which lives in the robomimic venv because it forces numpy<2, and robomimic itself).
ALLOWED_MISSING = {m for m in os.environ.get("IMLE_TESTS_WITHOUT", "").split(",") if m}


def _missing_package_skip(report) -> str | None:
    """The module a skip report blames on a failed import, if that is why it skipped."""
    if not (os.environ.get("CI") and report.skipped and isinstance(report.longrepr, tuple)):
        return None
    reason = str(report.longrepr[2])
    marker = "could not import '"
    if marker not in reason:
        return None
    module = reason.split(marker, 1)[1].split("'", 1)[0]
    return None if module.split(".")[0] in ALLOWED_MISSING else module


def _fail_missing(report) -> None:
    module = _missing_package_skip(report)
    if module is not None:
        report.outcome = "failed"
        report.longrepr = (f"CI=true: skipped because {module!r} is not installed; an extra "
                           "that the tests need has lost it (or set IMLE_TESTS_WITHOUT)")


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    outcome = yield
    _fail_missing(outcome.get_result())


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    _fail_missing(outcome.get_result())
