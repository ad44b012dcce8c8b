"""``render_mode="rgb_array"``: images of the current state, drawn by the server's rasteriser.

The pictures are checked against the state (Pendulum's rod points where its angle says,
CartPole's cart stands at its x), against the GIF the server's RenderEpisode encoder makes of
the same seeded episode (``examples/python_gifs.rs``), and against Gymnasium's conventions
(shape, dtype, metadata, checkers, the vector form's tuple).
"""

from __future__ import annotations

import io
import math
import re
import sys
import threading
import time
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gymnasium_check_env
from PIL import Image

import dojo_envs

# Gymnasium's sizes for its own versions (Pendulum 500x500, CartPole and LunarLander 600x400);
# FetchReach's side and top views side by side are 600x272.
SHAPES = {
    "dojo/Pendulum-v1": (500, 500, 3),
    "dojo/CartPole-v1": (400, 600, 3),
    "dojo/LunarLanderContinuous-v3": (400, 600, 3),
    "dojo/FetchReach-v4": (272, 600, 3),
    "dojo/FetchReachDense-v4": (272, 600, 3),
    "dojo/LunarLander-v3": (400, 600, 3),
    "dojo/MountainCar-v0": (400, 600, 3),
    "dojo/Acrobot-v1": (500, 500, 3),
}
# One frame per simulated step: Pendulum's dt is 0.05 s (Gymnasium says 30 fps for its
# Pendulum, whose dt is also 0.05 s), CartPole's 0.02, LunarLander's 1/50, FetchReach's 0.04,
# Acrobot's 0.2 (Gymnasium says 15). MountainCar has no time unit; it plays at Gymnasium's 30.
FPS = {
    "dojo/Pendulum-v1": 20,
    "dojo/CartPole-v1": 50,
    "dojo/LunarLanderContinuous-v3": 50,
    "dojo/FetchReach-v4": 25,
    "dojo/FetchReachDense-v4": 25,
    "dojo/LunarLander-v3": 50,
    "dojo/MountainCar-v0": 30,
    "dojo/Acrobot-v1": 5,
}
ROD = (204, 77, 77)
ALLOWED_WARNINGS = re.compile(r"infinity|symmetric and normalized")


def pixels_of(image: np.ndarray, colour: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of the pixels exactly ``colour``."""
    return np.nonzero(np.all(image == np.asarray(colour, dtype=np.uint8), axis=-1))


def pendulum_at(theta: float, **kwargs) -> np.ndarray:
    """Pendulum's picture at angle ``theta`` (0 upright, as Gymnasium's), at rest."""
    env = gymnasium.make("dojo/Pendulum-v1", render_mode="rgb_array", **kwargs)
    env.reset(seed=0, options={"state": [theta, 0.0]})
    return env.render()


@pytest.mark.parametrize("env_id", dojo_envs.ENV_IDS)
def test_render_gives_a_new_uint8_rgb_array_per_call(env_id):
    env = gymnasium.make(env_id, render_mode="rgb_array")
    assert env.metadata["render_modes"] == ["rgb_array"]
    assert env.metadata["render_fps"] == FPS[env_id]
    env.reset(seed=0)
    first = env.render()
    assert isinstance(first, np.ndarray) and first.dtype == np.uint8
    assert first.shape == SHAPES[env_id] and first.flags["C_CONTIGUOUS"]
    assert first.std() > 0, "a blank picture"
    kept = first.copy()
    again = env.render()
    assert again is not first and np.array_equal(again, kept), "same state, same picture"
    again[:] = 0
    np.testing.assert_array_equal(first, kept)  # each call's array is its own


@pytest.mark.parametrize("env_id", dojo_envs.ENV_IDS)
def test_gymnasium_env_checker_with_rgb_array(env_id):
    env = gymnasium.make(env_id, render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gymnasium_check_env(env.unwrapped)
    messages = [str(w.message) for w in caught if not ALLOWED_WARNINGS.search(str(w.message))]
    assert messages == []


def test_pendulum_rod_points_where_the_angle_says_and_moves():
    h, w, _ = SHAPES["dojo/Pendulum-v1"]
    # The view is 2.2 rod lengths wide around the pivot at the centre.
    scale = w / 2.2
    for theta in [0.0, math.pi / 2, math.pi, -math.pi / 2, 0.7, -2.5]:
        rows, cols = pixels_of(pendulum_at(theta), ROD)
        assert len(rows) > 1000, f"theta {theta}: {len(rows)} rod pixels"
        # From the pivot, the rod lies along (-sin theta, cos theta): theta counter-clockwise
        # from upright, as Gymnasium draws it, y up (image rows go down) ...
        dx, dy = cols + 0.5 - w / 2, h / 2 - (rows + 0.5)
        seen = math.atan2(-dx.mean(), dy.mean())
        assert abs(math.remainder(seen - theta, 2 * math.pi)) < 0.01, (theta, seen)
        # ... and its round end (a cap of half its width, 0.1 l) is 1.1 l from the pivot.
        assert abs(np.hypot(dx, dy).max() - 1.1 * scale) < 1.5, (theta, np.hypot(dx, dy).max())
    # A quarter turn counter-clockwise (theta = pi/2) is level to the left: no red pixel right
    # of the pivot's round cap, and the other way round for -pi/2.
    _, cols = pixels_of(pendulum_at(math.pi / 2), ROD)
    assert cols.max() < w / 2 + 0.1 * scale + 2 and cols.min() < 5
    _, cols = pixels_of(pendulum_at(-math.pi / 2), ROD)
    assert cols.min() > w / 2 - 0.1 * scale - 2 and cols.max() > w - 5
    # Falling from level, the picture changes and the rod's middle goes down.
    env = gymnasium.make("dojo/Pendulum-v1", render_mode="rgb_array")
    env.reset(seed=0, options={"state": [math.pi / 2, 0.0]})
    before = env.render()
    for _ in range(5):
        env.step(np.zeros(1, dtype=np.float32))
    after = env.render()
    assert not np.array_equal(before, after)
    assert pixels_of(after, ROD)[0].mean() > pixels_of(before, ROD)[0].mean() + 10


def test_cartpole_cart_stands_at_its_x():
    h, w, _ = SHAPES["dojo/CartPole-v1"]
    env = gymnasium.make("dojo/CartPole-v1", render_mode="rgb_array")
    centres = []
    for x in [-1.5, 0.0, 1.5]:
        env.reset(seed=0, options={"state": [x, 0.0, 0.0, 0.0]})
        image = env.render()
        rows, cols = pixels_of(image, (0, 0, 0))
        # The cart (0.24 m high, 30 pixels) is black, like the thin track line: keep the
        # columns with many black pixels.
        counts = np.bincount(cols, minlength=w)
        cart = np.flatnonzero(counts > 10)
        centre = (cart.min() + cart.max()) / 2
        # 4.8 m across the image, x = 0 in the middle: 125 pixels per metre, as Gymnasium's.
        assert abs(centre - (w / 2 + x * w / 4.8)) < 2, (x, centre)
        assert 0.4 * w / 4.8 - 2 < cart.max() - cart.min() + 1 < 0.4 * w / 4.8 + 2
        centres.append(centre)
    assert centres[0] < centres[1] < centres[2]


def test_render_width_sets_the_size_and_bad_widths_are_refused():
    assert pendulum_at(0.0, render_width=300).shape == (300, 300, 3)
    cartpole = gymnasium.make("dojo/CartPole-v1", render_mode="rgb_array", render_width=240)
    cartpole.reset(seed=0)
    assert cartpole.render().shape == (160, 240, 3)
    assert cartpole.spec.kwargs["render_width"] == 240
    for width in [8, 801, 2**40]:
        with pytest.raises(ValueError, match=rf"render_width: {width} is outside 16 to 800"):
            gymnasium.make("dojo/Pendulum-v1", render_mode="rgb_array", render_width=width)
    for width in [0, -3, 2.5, "wide", True]:
        with pytest.raises(ValueError, match="render_width must be a positive integer"):
            gymnasium.make("dojo/Pendulum-v1", render_mode="rgb_array", render_width=width)
    # FetchReach is 2.2 times wider than high: 20 pixels wide would be 9 high.
    with pytest.raises(ValueError, match="render_width: at 20 pixels wide .* 9 pixels high"):
        dojo_envs.make_vec("dojo/FetchReach-v4", 2, render_mode="rgb_array", render_width=20)


def test_render_mode_none_draws_nothing_and_rendering_changes_nothing():
    env = gymnasium.make("dojo/LunarLanderContinuous-v3")
    assert env.render_mode is None and env.metadata["render_fps"] == 50
    env.reset(seed=0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert env.unwrapped.render() is None
    assert any("without specifying any render mode" in str(w.message) for w in caught)

    def trajectory(render_mode):
        e = gymnasium.make("dojo/LunarLanderContinuous-v3", render_mode=render_mode)
        obs, _ = e.reset(seed=3)
        out = [obs]
        rng = np.random.default_rng(0)
        for _ in range(60):
            obs, _, terminated, truncated, _ = e.step(rng.uniform(-1, 1, 2).astype(np.float32))
            out.append(obs)
            if render_mode:
                e.render()
            if terminated or truncated:
                break
        return np.array(out)

    assert trajectory(None).tobytes() == trajectory("rgb_array").tobytes()


def test_unsupported_render_modes_name_the_supported_one():
    message = r"render_mode='human' is not supported: dojo environments render 'rgb_array'"
    with pytest.raises(dojo_envs.RenderModeNotAvailable, match=message):
        dojo_envs.DojoEnv("CartPole-v1", render_mode="human")
    with pytest.raises(ValueError, match=message):
        dojo_envs.make_vec("dojo/CartPole-v1", 2, render_mode="human")
    # gymnasium.make passes modes it cannot wrap through (with a warning) to the environment.
    with pytest.warns(UserWarning, match="not in the possible render_modes"):
        with pytest.raises(ValueError, match="render_mode='ansi' is not supported"):
            gymnasium.make("dojo/CartPole-v1", render_mode="ansi")
    # ... and builds rgb_array_list from rgb_array with its RenderCollection wrapper.
    listing = gymnasium.make("dojo/CartPole-v1", render_mode="rgb_array_list")
    listing.reset(seed=0)
    listing.step(np.zeros(1, dtype=np.float32))
    frames = listing.render()
    assert len(frames) == 2 and frames[0].shape == SHAPES["dojo/CartPole-v1"]


@pytest.mark.parametrize("env_id", dojo_envs.ENV_IDS)
def test_vector_render_is_a_tuple_of_each_copys_picture(env_id):
    venv = dojo_envs.make_vec(env_id, 3, render_mode="rgb_array")
    assert venv.metadata["render_modes"] == ["rgb_array"]
    assert venv.metadata["render_fps"] == FPS[env_id]
    assert venv.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.SAME_STEP
    venv.reset(seed=5)
    images = venv.render()
    assert isinstance(images, tuple) and len(images) == 3
    # Copy i is seeded with 5 + i: the single environment with that seed draws the same.
    single = gymnasium.make(env_id, render_mode="rgb_array")
    for i, image in enumerate(images):
        assert image.dtype == np.uint8 and image.shape == SHAPES[env_id]
        single.reset(seed=5 + i)
        np.testing.assert_array_equal(image, single.render())
    assert not np.array_equal(images[0], images[1]), "different seeds, different pictures"
    venv.step(venv.action_space.sample())
    assert all(not np.shares_memory(a, b) for a, b in zip(images, venv.render(), strict=True))


def test_gymnasium_make_vec_and_render_mode_none():
    venv = gymnasium.make_vec("dojo/Pendulum-v1", 2, render_mode="rgb_array", render_width=64)
    venv.reset(seed=0)
    assert [i.shape for i in venv.render()] == [(64, 64, 3)] * 2
    plain = dojo_envs.make_vec("dojo/Pendulum-v1", 2)
    plain.reset(seed=0)
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        assert plain.render() is None


def gif_colours(image: np.ndarray) -> np.ndarray:
    """``image`` in the server GIF's fixed palette (``src/render.rs``: ``index``, ``palette``).

    A grey when the channels are within 12 of each other (one of 40 levels), otherwise the
    nearest of a 6x6x6 colour cube.
    """
    c = image.astype(np.int64)
    grey = (c.max(-1) - c.min(-1)) < 12
    level = (c.sum(-1) // 3 * 39 + 127) // 255
    cube = (c * 5 + 127) // 255 * 51
    return np.where(grey[..., None], (level * 255 // 39)[..., None], cube).astype(np.uint8)


@pytest.mark.parametrize("env_id", dojo_envs.ENV_IDS)
def test_pictures_are_the_server_gif_of_the_same_episode(env_id, server_gifs):
    folder, index = server_gifs
    ref = index[env_id.removeprefix("dojo/")]
    gif = Image.open(io.BytesIO((folder / ref["gif"]).read_bytes()))
    env = gymnasium.make(env_id, render_mode="rgb_array", render_width=ref["width"])
    env.reset(seed=ref["seed"])
    images = [env.render()]
    discrete = isinstance(env.action_space, gymnasium.spaces.Discrete)
    for bits in ref["actions"]:
        action = np.asarray(bits, dtype=np.uint32).view(np.float32)
        env.step(int(action[0]) if discrete else action)
        images.append(env.render())
    assert gif.n_frames == len(images) == len(ref["actions"]) + 1
    for k, image in enumerate(images):
        gif.seek(k)
        served = np.asarray(gif.convert("RGB"))
        assert served.shape == image.shape, k
        assert np.array_equal(gif_colours(image), served), f"{env_id} image {k}"


def test_drawing_releases_the_gil():
    # A thread renders 64 LunarLander copies five times while the main thread runs Python,
    # noting the time at every turn of its loop. Had a call held the GIL, the main thread could
    # not run inside it (but for a switch interval, 0.5 ms here, before the drawing starts);
    # released, it runs through most of each call, as much as the machine's other work lets it.
    venv = dojo_envs.make_vec(
        "dojo/LunarLanderContinuous-v3", 64, render_mode="rgb_array", render_width=800
    )
    venv.reset(seed=0)
    venv.render()
    calls: list[tuple[float, float]] = []

    def draw():
        for _ in range(5):
            start = time.perf_counter()
            venv.render()
            calls.append((start, time.perf_counter()))

    interval = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    ticks = []
    worker = threading.Thread(target=draw)
    try:
        worker.start()
        while worker.is_alive():
            ticks.append(time.perf_counter())
    finally:
        worker.join()
        sys.setswitchinterval(interval)
    at = np.asarray(ticks)
    shares = []
    for start, end in calls:
        # The part of the call the main thread ran in: its 0.1 ms slots holding a tick.
        slots = np.unique(((at[(at > start) & (at < end)] - start) / 1e-4).astype(np.int64))
        shares.append(len(slots) * 1e-4 / (end - start))
    assert min(end - start for start, end in calls) > 0.005, calls
    assert max(shares) > 0.3, shares
