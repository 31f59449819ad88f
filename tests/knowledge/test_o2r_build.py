"""Building an O2R matrix against a scripted chat server on 127.0.0.1.

The server (tests/knowledge/fake_llm.py) answers in the OpenAI chat completions format; the
tests check prompting, parsing, retries, caching, error handling and the CLI, not knowledge.
"""

from __future__ import annotations

import argparse
import json
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from lrognav.categories import GIBSON_OBJECTS, GIBSON_ROOMS, MP3D_ROOMS
from lrognav.cli import CliError
from lrognav.cli import o2r as o2r_cli
from lrognav.knowledge.build import O2RBuildError, build_matrix
from lrognav.knowledge.llm import (
    CachedChat,
    ChatClient,
    ChatParams,
    LLMConnectionError,
    LLMHTTPError,
    LLMResponseError,
    LLMTimeoutError,
    ResponseCache,
)
from lrognav.knowledge.o2r import O2RMatrix
from lrognav.knowledge.prompts import display_name
from tests.knowledge.fake_llm import (
    ScriptedServer,
    completion,
    good_answer,
    question_of,
    scripted_score,
)

TWO_OBJECTS = ["chair", "potted plant"]


def expected(kind: str, objects: list[str], n_rooms: int) -> np.ndarray:
    return np.array(
        [[scripted_score(kind, display_name(o), j) for j in range(n_rooms)] for o in objects]
    )


def well_formed(body: dict) -> tuple[int, dict]:
    return 200, completion(good_answer(body))


def chat_for(server: ScriptedServer, cache: Path | None = None, **kwargs) -> CachedChat:
    client = ChatClient(server.base_url, "scripted-model", **kwargs)
    return CachedChat(client, ResponseCache(cache))


def run_cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="lrognav")
    o2r_cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)


def test_well_formed_answers_make_the_matrix() -> None:
    with ScriptedServer(well_formed) as server:
        chat = chat_for(server, api_key="sk-test")
        matrix = build_matrix(
            chat,
            "gibson",
            ChatParams(temperature=0.2),
            base_url=server.base_url,
            objects=TWO_OBJECTS,
        )
    assert len(server.requests) == 4
    np.testing.assert_allclose(matrix.positive, expected("positive", TWO_OBJECTS, 19))
    np.testing.assert_allclose(matrix.negative, expected("negative", TWO_OBJECTS, 19))
    np.testing.assert_allclose(matrix.score, matrix.positive - matrix.negative)
    assert matrix.rooms == GIBSON_ROOMS
    body = server.requests[0]
    assert body["model"] == "scripted-model"
    assert body["temperature"] == 0.2
    assert [m["role"] for m in body["messages"]] == ["system", "user"]
    user = body["messages"][1]["content"]
    assert "Which of the following rooms would you expect to find a chair in?" in user
    assert "Think step by step" in user
    assert "child's room" in user and "SCORES:" in user
    negative = server.requests[1]["messages"][1]["content"]
    assert "Which of the following rooms is least likely to be relevant for the chair?" in negative
    assert server.headers[0]["Authorization"] == "Bearer sk-test"
    p = matrix.provenance
    assert p["model"] == "scripted-model" and p["base_url"] == server.base_url
    assert p["parameters"] == {"temperature": 0.2}
    assert "would you expect to find" in p["prompts"]["positive"]
    assert p["date"].startswith("20") and p["requests_sent"] == 4
    assert p["attempts"]["chair"] == {"positive": 1, "negative": 1}


def test_malformed_then_good_is_retried_with_the_error_fed_back() -> None:
    def first_bad(body: dict) -> tuple[int, dict]:
        if len(body["messages"]) == 2:
            return 200, completion("The chair goes in the dining room, mostly.")
        return 200, completion(good_answer(body))

    with ScriptedServer(first_bad) as server:
        matrix = build_matrix(
            chat_for(server), "gibson", ChatParams(), max_retries=2, objects=["bed"]
        )
    assert len(server.requests) == 4
    retry = server.requests[1]["messages"]
    assert [m["role"] for m in retry] == ["system", "user", "assistant", "user"]
    assert retry[2]["content"] == "The chair goes in the dining room, mostly."
    assert "could not read the scores" in retry[3]["content"]
    assert "SCORES:" in retry[3]["content"]
    np.testing.assert_allclose(matrix.positive, expected("positive", ["bed"], 19))
    assert matrix.provenance["attempts"]["bed"] == {"positive": 2, "negative": 2}
    assert "no SCORES: line" in matrix.provenance["answer_errors"]["bed"]["positive"][0]


def test_missing_rooms_are_retried() -> None:
    def drop_garage(body: dict) -> tuple[int, dict]:
        answer = good_answer(body)
        if len(body["messages"]) == 2:
            kind, obj, rooms = question_of(body)
            scores = {r: 0.5 for r in rooms if r != "garage"}
            answer = "SCORES:\n" + json.dumps(scores)
        return 200, completion(answer)

    with ScriptedServer(drop_garage) as server:
        build_matrix(chat_for(server), "gibson", ChatParams(), objects=["tv"])
    assert (
        "missing scores for 1 of 19 rooms: garage" in server.requests[1]["messages"][3]["content"]
    )


def test_always_malformed_fails_clearly_after_the_retry_budget() -> None:
    with (
        ScriptedServer(lambda body: (200, completion("I cannot decide."))) as server,
        pytest.raises(O2RBuildError) as failure,
    ):
        build_matrix(chat_for(server), "gibson", ChatParams(), max_retries=2)
    assert len(server.requests) == 3
    message = str(failure.value)
    assert "positive question about 'chair'" in message
    assert "3 attempts" in message and "no SCORES: line" in message


def test_http_500_is_a_clear_error() -> None:
    def broken(body: dict) -> tuple[int, dict]:
        return 500, {"error": {"message": "model exploded"}}

    with ScriptedServer(broken) as server, pytest.raises(LLMHTTPError) as failure:
        build_matrix(chat_for(server), "gibson", ChatParams())
    assert failure.value.status == 500
    assert "HTTP 500" in str(failure.value) and "model exploded" in str(failure.value)
    assert server.base_url in str(failure.value)


def test_http_401_hints_at_the_key() -> None:
    with (
        ScriptedServer(lambda body: (401, "unauthorised")) as server,
        pytest.raises(LLMHTTPError, match="api-key-env"),
    ):
        chat_for(server).complete([{"role": "user", "content": "hi"}], ChatParams())


def test_server_down_is_a_clear_error() -> None:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    client = ChatClient(f"http://127.0.0.1:{port}/v1", "m", timeout_s=5)
    with pytest.raises(LLMConnectionError, match="connection refused"):
        client.complete([{"role": "user", "content": "hi"}])


def test_timeout_is_a_clear_error() -> None:
    release = threading.Event()

    def slow(body: dict) -> tuple[int, dict]:
        release.wait(5)
        return 200, completion("late")

    with ScriptedServer(slow) as server:
        client = ChatClient(server.base_url, "m", timeout_s=0.3)
        started = time.monotonic()
        with pytest.raises(LLMTimeoutError, match=r"within 0.3 s"):
            client.complete([{"role": "user", "content": "hi"}])
        assert time.monotonic() - started < 3
        release.set()


def test_a_body_that_is_no_chat_completion_is_a_clear_error() -> None:
    with (
        ScriptedServer(lambda body: (200, {"result": "ok"})) as server,
        pytest.raises(LLMResponseError, match="choices"),
    ):
        chat_for(server).complete([{"role": "user", "content": "hi"}], ChatParams())
    with (
        ScriptedServer(lambda body: (200, "<html>proxy login</html>")) as server,
        pytest.raises(LLMResponseError, match="did not answer with JSON"),
    ):
        chat_for(server).complete([{"role": "user", "content": "hi"}], ChatParams())


def test_the_cache_makes_a_rerun_send_no_request(tmp_path: Path) -> None:
    cache = tmp_path / "answers.jsonl"

    def first_bad(body: dict) -> tuple[int, dict]:
        if len(body["messages"]) == 2:
            return 200, completion("no idea")
        return 200, completion(good_answer(body))

    with ScriptedServer(first_bad) as server:
        first = build_matrix(chat_for(server, cache), "gibson", ChatParams(), objects=TWO_OBJECTS)
    assert len(server.requests) == 8
    assert len(cache.read_text().splitlines()) == 8
    with ScriptedServer(first_bad) as server:
        chat = chat_for(server, cache)
        again = build_matrix(chat, "gibson", ChatParams(), objects=TWO_OBJECTS)
    assert server.requests == []
    assert chat.cache_hits == 8 and again.provenance["requests_sent"] == 0
    np.testing.assert_array_equal(first.score, again.score)
    # Other sampling parameters are other questions.
    with ScriptedServer(well_formed) as server:
        build_matrix(
            chat_for(server, cache), "gibson", ChatParams(temperature=0.7), objects=["bed"]
        )
    assert len(server.requests) == 2


def test_a_damaged_cache_line_is_skipped(tmp_path: Path) -> None:
    cache = tmp_path / "answers.jsonl"
    with ScriptedServer(well_formed) as server:
        build_matrix(chat_for(server, cache), "gibson", ChatParams(), objects=["bed"])
    with cache.open("a") as out:
        out.write('{"key": "abc", "respon')
    assert ResponseCache(cache).skipped_lines == [3]
    with ScriptedServer(well_formed) as server:
        build_matrix(chat_for(server, cache), "gibson", ChatParams(), objects=["bed", "tv"])
    assert len(server.requests) == 2
    # The new answers start on a line of their own.
    assert len(ResponseCache(cache)) == 4 and ResponseCache(cache).skipped_lines == [3]


def test_mp3d_vocabulary_round_trip() -> None:
    with ScriptedServer(well_formed) as server:
        matrix = build_matrix(chat_for(server), "mp3d", ChatParams(), objects=["tv_monitor"])
    assert matrix.rooms == MP3D_ROOMS
    np.testing.assert_allclose(
        matrix.positive, expected("positive", ["tv_monitor"], len(MP3D_ROOMS))
    )
    assert "find a TV monitor in?" in server.requests[0]["messages"][1]["content"]


# ---- CLI -----------------------------------------------------------------------------------


def test_cli_build_writes_the_matrix_and_reports_progress(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    monkeypatch.setenv("O2R_TEST_KEY", "sk-cli")
    out = tmp_path / "o2r.json"
    with ScriptedServer(well_formed) as server:
        argv = [
            "o2r", "build", "--vocab", "gibson", "--base-url", server.base_url,
            "--model", "scripted-model", "--api-key-env", "O2R_TEST_KEY", "--out", str(out),
            "--temperature", "0", "--max-retries", "1",
        ]  # fmt: skip
        assert run_cli(argv) == 0
        assert len(server.requests) == 2 * len(GIBSON_OBJECTS)
        assert {h["Authorization"] for h in server.headers} == {"Bearer sk-cli"}
        err = capsys.readouterr().err
        assert "[1/15] chair: positive 1 attempt; negative 1 attempt" in err
        assert "[15/15] bottle" in err and "30 requests sent" in err
        matrix = O2RMatrix.load(out)
        assert matrix.vocabulary == "gibson"
        np.testing.assert_allclose(matrix.positive, expected("positive", list(GIBSON_OBJECTS), 19))
        assert matrix.provenance["max_retries"] == 1
        cache = tmp_path / "o2r.cache.jsonl"
        assert len(cache.read_text().splitlines()) == 30
        # The rerun is free.
        assert run_cli(argv) == 0
        assert len(server.requests) == 30
        assert "0 requests sent, 30 answers from the cache" in capsys.readouterr().err


def test_cli_dry_run_prints_the_prompts_and_sends_nothing(
    capsys: pytest.CaptureFixture,
) -> None:
    with ScriptedServer(well_formed) as server:
        argv = ["o2r", "build", "--vocab", "mp3d", "--base-url", server.base_url, "--dry-run"]
        assert run_cli(argv) == 0
    assert server.requests == []
    out = capsys.readouterr().out
    assert out.count("===== ") == 42
    assert "Which of the following rooms would you expect to find a chest of drawers in?" in out
    assert "Which of the following rooms is least likely to be relevant for the clothes?" in out


def test_cli_errors_are_cli_errors(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("O2R_UNSET_KEY", raising=False)
    with pytest.raises(CliError, match="--base-url and --model"):
        run_cli(["o2r", "build", "--vocab", "gibson"])
    with pytest.raises(CliError, match="O2R_UNSET_KEY"):
        run_cli(
            ["o2r", "build", "--base-url", "http://127.0.0.1:9/v1", "--model", "m",
             "--api-key-env", "O2R_UNSET_KEY"]
        )  # fmt: skip
    with pytest.raises(CliError, match="not an http"):
        run_cli(["o2r", "build", "--base-url", "127.0.0.1:9", "--model", "m"])
    with (
        ScriptedServer(lambda body: (500, {"error": {"message": "boom"}})) as server,
        pytest.raises(CliError, match=r"HTTP 500.*boom.*cached in"),
    ):
        run_cli(
            ["o2r", "build", "--base-url", server.base_url, "--model", "m",
             "--out", str(tmp_path / "x.json")]
        )  # fmt: skip
    with (
        ScriptedServer(lambda body: (200, completion("dunno"))) as server,
        pytest.raises(CliError, match="no readable scores after 2 attempts"),
    ):
        run_cli(
            ["o2r", "build", "--base-url", server.base_url, "--model", "m",
             "--max-retries", "1", "--out", str(tmp_path / "y.json")]
        )  # fmt: skip
    assert not (tmp_path / "y.json").exists()
