"""The pygame windows people use (mouse teleop, Push-T's ``render_mode="human"``), driven
on a virtual X screen (Debian's ``xvfb``) with a scripted pointer (``xdotool``).

Each scenario runs in a fresh interpreter whose SDL talks to that screen, so the dummy
video driver of the rest of the suite does not apply to it.
"""

import json
import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

TOOLS = ("Xvfb", "xdotool")


@pytest.fixture(scope="module")
def display():
    missing = [t for t in TOOLS if shutil.which(t) is None]
    if missing:
        message = f"needs {missing} (Debian packages xvfb, xdotool)"
        if os.environ.get("CI"):
            pytest.fail(message + ": .ci/run installs them")
        pytest.skip(message)
    for number in range(91, 120):
        if not os.path.exists(f"/tmp/.X11-unix/X{number}"):
            break
    name = f":{number}"
    server = subprocess.Popen(["Xvfb", name, "-screen", "0", "800x600x24", "-nolisten", "tcp"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 30
    while not os.path.exists(f"/tmp/.X11-unix/X{number}"):
        if server.poll() is not None or time.monotonic() > deadline:
            pytest.fail("Xvfb did not start")
        time.sleep(0.05)
    yield name
    server.terminate()
    server.wait(timeout=10)


def run_on(display: str, code: str) -> dict:
    env = {**os.environ, "DISPLAY": display, "SDL_VIDEODRIVER": "x11",
           "SDL_AUDIODRIVER": "dummy"}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


MOUSE_SCRIPT = r"""
import json, subprocess, sys
import numpy as np
from imle_gym.demos import load
from imle_gym.demos.store import DemoWriter
from imle_gym.envs.real_robot import RealRobotEnv
from imle_gym.real import RobotServer, SimDriver
from imle_gym.real.record import MouseTeleop, record

OUT = sys.argv[1]
server = RobotServer(SimDriver("imle/PushT-v0"), bind="127.0.0.1:0", token="x" * 16,
                     lockstep=True, watchdog_s=30)
server.start_thread()
env = RealRobotEnv(server.endpoint, token="x" * 16, render_mode="rgb_array")


def xdo(*args):
    subprocess.run(["xdotool", *map(str, args)], check=True)


class ScriptedPointer(MouseTeleop):
    # Moves the real X pointer along PATH before each act(); presses and releases the
    # left button where the script says, and presses Escape at the end.
    PATH = [(100 + 12 * i, 300 - 7 * i) for i in range(12)]
    RELEASE_AT = 8

    def reset(self, seed):
        super().reset(seed)
        self.i = 0
        self.window = self.pygame.display.get_wm_info()["window"]
        # A button pressed before the window is mapped and under the pointer goes to the
        # root window and is lost: wait until SDL sees the pointer inside the window.
        pg = self.pygame
        xdo("mousemove", "--window", self.window, "--sync", 1, 1)
        self._wait(lambda: pg.mouse.get_focused() and pg.mouse.get_pos() == (1, 1))
        self.last = None

    def act(self, obs):
        if self.i == len(self.PATH):
            xdo("key", "--window", self.window, "Escape")
            return self._until(lambda action: action is None)
        x, y = self.PATH[self.i]  # distinct points: --sync waits for the pointer to move
        held = self.i < self.RELEASE_AT
        if self.i == self.RELEASE_AT:
            xdo("mouseup", 1)
        xdo("mousemove", "--window", self.window, "--sync", x, y)
        if self.i == 0:
            xdo("mousedown", 1)
        self.i += 1
        pg = self.pygame
        return self._until(lambda action: action is not None and (
            pg.mouse.get_pressed()[0] == held and pg.mouse.get_pos() == (x, y)))

    def _until(self, ready):
        # X events reach SDL asynchronously: act again until the button and the pointer
        # are where the script put them (the last act() then read exactly that state).
        box = []
        self._wait(lambda: ready(box.append(MouseTeleop.act(self, None)) or box[-1]))
        return box[-1]

    def _wait(self, ready):
        for _ in range(2000):
            self.pygame.event.pump()
            if ready():
                return
            self.pygame.time.wait(5)
        raise RuntimeError("the pointer event never arrived")


teleop = ScriptedPointer(env)
writer = DemoWriter(OUT, "imle/PushT-v0", {})
summary = record(env, teleop, writer, 1, seed=0)
writer.close()
env.close()
server.stop()
actions = load(OUT)[0].actions
print(json.dumps({"actions": actions.tolist(), "path": ScriptedPointer.PATH,
                  "release_at": ScriptedPointer.RELEASE_AT, "summary": summary}))
"""


def test_mouse_teleop_records_the_pointer_path(display, tmp_path):
    result = run_on(display, MOUSE_SCRIPT.replace("sys.argv[1]", repr(str(tmp_path / "m.hdf5"))))
    actions, path, release = np.array(result["actions"]), result["path"], result["release_at"]
    assert len(actions) == len(path)  # Escape ended the episode after the scripted moves
    # 512-pixel window over Push-T's 512-unit workspace: the action is the pointer.
    np.testing.assert_allclose(actions[:release], path[:release], atol=1e-3)
    # Button released: the target holds still while the pointer moves on.
    np.testing.assert_allclose(actions[release:], [path[release - 1]] * (len(path) - release),
                               atol=1e-3)


HUMAN_SCRIPT = r"""
import json, pygame
import numpy as np
import imle_gym

env = imle_gym.make("imle/PushT-v0", render_mode="human")
twin = imle_gym.make("imle/PushT-v0", render_mode="rgb_array")
for e in (env, twin):
    e.reset(seed=3)
    for _ in range(5):
        e.step(np.array([200.0, 300.0]))
shown = pygame.surfarray.array3d(pygame.display.get_surface()).transpose(1, 0, 2)
frame = twin.render()
print(json.dumps({"driver": pygame.display.get_driver(), "shape": list(shown.shape),
                  "frame_shape": list(frame.shape),
                  "max_diff": int(np.abs(shown.astype(int) - frame.astype(int)).max()),
                  "window": pygame.display.get_wm_info().get("window")}))
env.close()
"""


def test_pusht_human_window_shows_the_scene(display):
    result = run_on(display, HUMAN_SCRIPT)
    assert result["driver"] == "x11" and result["window"]
    assert result["shape"] == result["frame_shape"] and result["max_diff"] == 0
