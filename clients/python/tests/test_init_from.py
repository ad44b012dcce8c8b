"""`init_from` on the client, offline: the InitFrom dataclass, its proto conversion both ways,
and `dojo-client start --init-from` parsing (no server needed)."""

from __future__ import annotations

import pytest

from dojo_client import InitFrom, JobSpec
from dojo_client import convert as cv
from dojo_client._proto.dojo.v1 import dojo_pb2 as pb
from dojo_client.cli import build_parser, init_from_args, main

from dojo_server import free_port


@pytest.mark.parametrize(
    ("given", "selector", "step"),
    [
        (InitFrom("job-3"), pb.CHECKPOINT_SELECTOR_LATEST, 0),
        (InitFrom("job-3", "best"), pb.CHECKPOINT_SELECTOR_BEST, 0),
        (InitFrom("job-3", 20_000, replay_buffer=True), pb.CHECKPOINT_SELECTOR_STEP, 20_000),
    ],
)
def test_a_spec_with_init_from_goes_to_the_proto_and_back(
    given: InitFrom, selector: int, step: int
) -> None:
    spec = JobSpec("sac", "Pendulum-v1", 40_000, init_from=given)
    msg = cv.spec_to_proto(spec)
    assert msg.HasField("init_from")
    assert msg.init_from.job_id == "job-3"
    assert msg.init_from.checkpoint == selector
    assert msg.init_from.step == step
    assert msg.init_from.replay_buffer is given.replay_buffer
    assert cv.spec_from_proto(msg) == spec


def test_a_spec_without_init_from_leaves_the_field_unset() -> None:
    msg = cv.spec_to_proto(JobSpec("sac", "Pendulum-v1", 1000))
    assert not msg.HasField("init_from")
    assert cv.spec_from_proto(msg).init_from is None


def test_an_unspecified_selector_from_the_server_is_the_latest() -> None:
    msg = pb.InitFrom(job_id="job-1")  # CHECKPOINT_SELECTOR_UNSPECIFIED
    assert cv.init_from_from_proto(msg) == InitFrom("job-1", "latest")


def test_a_job_shows_the_step_it_started_from() -> None:
    spec = cv.spec_to_proto(JobSpec("td3", "Pendulum-v1", 9000, init_from=InitFrom("job-2", 4000)))
    job = cv.job(pb.Job(job_id="job-5", spec=spec, state=pb.JOB_STATE_RUNNING, init_from_step=4000))
    assert job.spec.init_from == InitFrom("job-2", 4000)
    assert job.init_from_step == 4000
    assert cv.job(pb.Job(job_id="job-6", state=pb.JOB_STATE_RUNNING)).init_from_step == 0


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("job-3", InitFrom("job-3", "latest")),
        ("job-3@latest", InitFrom("job-3", "latest")),
        ("job-3@BEST", InitFrom("job-3", "best")),
        ("job-3@20000", InitFrom("job-3", 20_000)),
    ],
)
def test_start_job_takes_a_job_id_with_an_optional_checkpoint(
    text: str, expected: InitFrom
) -> None:
    assert InitFrom.parse(text) == expected
    assert cv.init_from(text) == expected
    assert cv.init_from(expected) is expected


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("job-3@", "names no checkpoint after '@'"),
        ("job-3@first", "checkpoint must be 'latest', 'best' or the step"),
        ("job-3@0", "a whole number > 0), not 0"),
        ("@best", "job_id must be a job id like 'job-1'"),
    ],
)
def test_bad_init_from_says_what_is_wrong(text: str, message: str) -> None:
    with pytest.raises(ValueError, match="init_from: ") as e:
        InitFrom.parse(text)
    assert message in str(e.value)
    assert "write JOB, JOB@latest, JOB@best or JOB@STEP" in str(e.value)


def test_init_from_refuses_other_types() -> None:
    with pytest.raises(TypeError, match="an InitFrom or a job id string"):
        cv.init_from(3)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="checkpoint must be"):
        InitFrom("job-1", True)  # a bool is not a step


def test_the_cli_reads_init_from_and_the_replay_buffer_flag() -> None:
    parser = build_parser()
    args = parser.parse_args(["start", "sac", "Pendulum-v1", "--steps", "40000"])
    assert init_from_args(args) is None
    argv = ["start", "sac", "Pendulum-v1", "--init-from", "job-3@20000", "--init-replay-buffer"]
    assert init_from_args(parser.parse_args(argv)) == InitFrom("job-3", 20_000, replay_buffer=True)
    argv = ["start", "td3", "Pendulum-v1", "--init-from", "job-4@best"]
    assert init_from_args(parser.parse_args(argv)) == InitFrom("job-4", "best")


def test_cli_init_from_usage_errors_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    address = ["--address", f"127.0.0.1:{free_port()}"]  # never reached: refused before a call
    assert main(address + ["start", "sac", "Pendulum-v1", "--init-from", "job-3@soon"]) == 2
    assert "argument --init-from: init_from: checkpoint must be" in capsys.readouterr().err
    assert main(address + ["start", "sac", "Pendulum-v1", "--init-replay-buffer"]) == 2
    assert capsys.readouterr().err.strip() == (
        "dojo-client: --init-replay-buffer needs --init-from"
    )
