"""`watch` across connection loss: a cut TCP connection, and a server restart (the job
resumes from its checkpoint; here the checkpoint is corrupted first, so it ends FAILED)."""

from __future__ import annotations

import threading
import time
from datetime import datetime, timedelta, timezone
from pathlib import Path

import pytest

import dojo_client
from dojo_client import Client, EpisodeEvent, Event, JobState, StateChangeEvent
from dojo_client.cli import main

from dojo_server import CuttingProxy, DojoServer
from helpers import long_job


def _assert_contiguous(events: list[Event]) -> None:
    seqs = [e.sequence for e in events]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "gap or duplicate in the stream"


def test_watch_resumes_after_the_connection_is_cut(client: Client) -> None:
    job = long_job(client, kind="cut")
    proxy = CuttingProxy(int(client.address.rsplit(":", 1)[1]))
    try:
        with Client(proxy.address) as via_proxy:
            events: list[Event] = []
            cut_at: datetime | None = None
            for event in via_proxy.watch(job.job_id, reconnect_timeout=10, timeout=30):
                events.append(event)
                if cut_at is None and isinstance(event, EpisodeEvent) and event.episode == 3:
                    cut_at = datetime.now(timezone.utc)
                    proxy.cut()
                # Events already buffered come first; go on until some recorded well after
                # the cut have arrived, which only a new connection can bring.
                if (
                    cut_at is not None
                    and event.time
                    and event.time > cut_at + timedelta(seconds=0.3)
                ):
                    break
            assert proxy.accepted >= 2, "the watch never had to reconnect"
            _assert_contiguous(events)
            episodes = [e.episode for e in events if isinstance(e, EpisodeEvent)]
            assert episodes == list(range(1, episodes[-1] + 1))

            # Without reconnecting, the same loss is an Unavailable error.
            with pytest.raises(dojo_client.Unavailable):
                for event in via_proxy.watch(job.job_id, reconnect=False, timeout=30):
                    if isinstance(event, EpisodeEvent) and event.episode == 2:
                        proxy.cut()
    finally:
        proxy.close()
        client.stop_job(job.job_id)


def test_watch_notices_a_silent_connection_and_resumes(client: Client) -> None:
    # No FIN, no RST: the proxy just stops forwarding. Keepalive pings find it out.
    job = long_job(client, kind="freeze")
    proxy = CuttingProxy(int(client.address.rsplit(":", 1)[1]))
    try:
        with Client(proxy.address, keepalive=0.5) as via_proxy:
            events: list[Event] = []
            frozen_at: datetime | None = None
            started = time.monotonic()
            for event in via_proxy.watch(job.job_id, reconnect_timeout=10, timeout=30):
                events.append(event)
                if frozen_at is None and isinstance(event, EpisodeEvent) and event.episode == 3:
                    frozen_at = datetime.now(timezone.utc)
                    proxy.freeze()
                if frozen_at and event.time and event.time > frozen_at + timedelta(seconds=0.3):
                    break
            assert proxy.accepted >= 2, "the watch never had to reconnect"
            assert time.monotonic() - started < 15
            _assert_contiguous(events)
    finally:
        proxy.close()
        client.stop_job(job.job_id)


def test_watch_rides_out_a_server_restart_and_failed_jobs_exit_1(
    data_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    server = DojoServer(data_dir, "--max-jobs", "1").start()
    try:
        with Client(server.address) as c:
            job = long_job(c, kind="restart")
            events: list[Event] = []
            errors: list[BaseException] = []

            def watch() -> None:
                try:
                    events.extend(c.watch(job.job_id, reconnect_timeout=30, timeout=60))
                except BaseException as e:  # noqa: BLE001 - reported by the main thread
                    errors.append(e)

            watcher = threading.Thread(target=watch)
            watcher.start()
            deadline = time.monotonic() + 30
            while c.get_job(job.job_id).checkpoint_step < 2000:
                assert time.monotonic() < deadline, "no checkpoint written"
                time.sleep(0.05)
            server.stop()  # the job checkpoints and stays RUNNING
            checkpoints = data_dir / "jobs" / job.job_id.removeprefix("job-") / "checkpoints"
            checkpoint = sorted(checkpoints.glob("step-*.safetensors"))[-1]
            checkpoint.write_bytes(b"not a checkpoint")
            time.sleep(0.5)  # the watcher is now retrying against a dead port
            server.start()  # same port, same data: the job resumes and fails to restore
            watcher.join(60)
            assert not watcher.is_alive() and not errors, errors

            _assert_contiguous(events)
            assert events[0].sequence == 1
            last = events[-1]
            assert isinstance(last, StateChangeEvent) and last.state is JobState.FAILED
            assert "checkpoint" in last.reason or "safetensors" in last.reason, last.reason
            final = c.get_job(job.job_id)
            assert final.state is JobState.FAILED and final.reason == last.reason

        # The CLI: watching a FAILED job exits 1; get succeeds.
        assert main(["--address", server.address, "watch", job.job_id, "--every", "1000"]) == 1
        assert "# FAILED:" in capsys.readouterr().out
        assert main(["--address", server.address, "get", job.job_id]) == 0
    finally:
        server.kill()


def test_a_submission_rides_out_a_restart_and_creates_its_job_once(
    data_dir: Path,
) -> None:
    server = DojoServer(data_dir, "--max-jobs", "1").start()
    try:
        with Client(server.address) as c:
            # The same key twice is the same job; the key with another spec is refused.
            first = c.start_job("sac", "Pendulum-v1", 500, request_id="fixed-key-1")
            again = c.start_job("sac", "Pendulum-v1", 500, request_id="fixed-key-1")
            assert again.job_id == first.job_id
            with pytest.raises(dojo_client.AlreadyExists, match="fixed-key-1"):
                c.start_job("sac", "Pendulum-v1", 600, request_id="fixed-key-1")

            server.stop()
            submitted: list[object] = []
            thread = threading.Thread(
                target=lambda: submitted.append(
                    c.start_job("sac", "Pendulum-v1", 500, name="across-restart", retry_for=30)
                )
            )
            thread.start()
            time.sleep(1.0)  # the call is retrying against a dead port
            assert thread.is_alive() and not submitted
            server.start()
            thread.join(30)
            assert not thread.is_alive() and len(submitted) == 1
            named = [j for j in c.list_jobs() if j.spec.name == "across-restart"]
            assert [j.job_id for j in named] == [submitted[0].job_id]  # type: ignore[attr-defined]
            with pytest.raises(dojo_client.Unavailable):
                server.stop()
                c.start_job("sac", "Pendulum-v1", 500, retry_for=0)
    finally:
        server.kill()
