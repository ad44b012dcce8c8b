"""RenderEpisode from Python: a finished job's episode as frames and as an animated GIF that
Pillow decodes to one image per frame, drawn (not blank) and moving; the CLI writes the GIF."""

from __future__ import annotations

from pathlib import Path

import pytest
from PIL import Image, ImageSequence, ImageStat

from dojo_client import Client, InvalidArgument
from dojo_client.cli import main as cli_main


def _images(path: Path) -> list[Image.Image]:
    with Image.open(path) as gif:
        assert gif.format == "GIF"
        return [frame.convert("RGB") for frame in ImageSequence.Iterator(gif)]


def _check_gif(path: Path, frames: int) -> None:
    images = _images(path)
    assert len(images) == frames
    for image in (images[0], images[-1]):
        # Not one colour: the shapes are drawn over the background.
        assert max(ImageStat.Stat(image).var) > 100.0
    assert images[0].tobytes() != images[-1].tobytes()


def test_render_returns_frames_actions_and_rewards(client: Client, finished_job) -> None:
    episode = client.render(finished_job.job_id, seed=5)
    assert episode.env_id == "Pendulum-v1"
    assert (episode.steps, len(episode.frames), len(episode.actions)) == (200, 201, 200)
    assert all(len(a) == 1 and -2.0 <= a[0] <= 2.0 for a in episode.actions)
    assert episode.episode_return == pytest.approx(sum(episode.rewards), abs=1e-9)
    assert not episode.random_policy and episode.policy_step > 0
    assert episode.truncated and not episode.terminated
    first, last = episode.frames[0].find("rod"), episode.frames[-1].find("rod")
    assert first is not None and last is not None and first.kind == "line"
    assert first.points != last.points
    assert episode.frames[0].view == pytest.approx((-1.1, -1.1, 1.1, 1.1))
    again = client.render(finished_job.job_id, seed=5)
    assert again.rewards == episode.rewards
    other = client.render(finished_job.job_id, seed=6)
    assert other.rewards != episode.rewards


def test_render_gif_decodes_in_pillow(client: Client, finished_job, tmp_path: Path) -> None:
    episode = client.render(finished_job.job_id, seed=5, gif=True, max_steps=60)
    assert episode.frames == [] and episode.steps == 60
    path = tmp_path / "episode.gif"
    path.write_bytes(episode.gif)
    _check_gif(path, 61)
    with Image.open(path) as gif:
        assert gif.size == (400, 400)
        assert gif.info["duration"] == 50  # ms: Pendulum's dt, so it plays in real time
    random = client.render(finished_job.job_id, seed=5, max_steps=60, random_policy=True)
    assert random.random_policy and random.actions != episode.actions
    with pytest.raises(InvalidArgument, match="max_steps"):
        client.render(finished_job.job_id, max_steps=10_001)
    with pytest.raises(InvalidArgument, match="width"):
        client.render(finished_job.job_id, gif=True, width=4000)


def test_cli_render_writes_a_gif(
    client: Client, finished_job, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "sub" / "episode.gif"
    argv = ["--address", client.address, "render", finished_job.job_id, "--out", str(out)]
    assert cli_main(argv + ["--best", "--seed", "3", "--width", "200"]) == 0
    printed = capsys.readouterr().out
    assert f"{out}: 200 steps of Pendulum-v1" in printed and "return" in printed
    _check_gif(out, 201)
    with Image.open(out) as gif:
        assert gif.size == (200, 200)
