import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("MUJOCO_GL", "egl")

import warnings  # noqa: E402

import pytest  # noqa: E402
import torch  # noqa: E402

# IMLE_TEST_THREADS=1 leaves a core to a training running beside the tests.
torch.set_num_threads(int(os.environ.get("IMLE_TEST_THREADS", "2")))
warnings.filterwarnings("ignore", message=".*symmetric and normalized.*")
warnings.filterwarnings("ignore", message=".*render_mode.*human.*")


from imle_gym.demos.shipped import shipped_demos  # noqa: E402

SHIPPED_PUSHT = shipped_demos("pusht")


@pytest.fixture(scope="session")
def pusht_demos():
    from imle_gym import demos

    return demos.load(SHIPPED_PUSHT)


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
