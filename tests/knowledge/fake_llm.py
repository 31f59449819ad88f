"""A scripted OpenAI-compatible chat server on 127.0.0.1 for the build tests.

It answers ``POST /v1/chat/completions`` with whatever a test's responder returns, records every
request body and header, and knows nothing about objects and rooms beyond what the tests script:
it exercises prompting, parsing, retries, caching and error handling, not knowledge.
"""

from __future__ import annotations

import json
import re
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

# (status, body): a dict body is sent as JSON, a str as text/plain.
Reply = tuple[int, dict[str, Any] | str]
Responder = Callable[[dict[str, Any]], Reply]


def completion(content: str, model: str = "scripted") -> dict[str, Any]:
    """An OpenAI chat completion body with one choice."""
    return {
        "id": "chatcmpl-test",
        "object": "chat.completion",
        "model": model,
        "choices": [
            {
                "index": 0,
                "message": {"role": "assistant", "content": content},
                "finish_reason": "stop",
            }
        ],
    }


def question_of(body: dict[str, Any]) -> tuple[str, str, list[str]]:
    """(kind, object, rooms as shown) of the first user message of a request."""
    user = next(m["content"] for m in body["messages"] if m["role"] == "user")
    rooms = re.search(r"^Rooms: (.+)$", user, re.MULTILINE).group(1).split(", ")
    positive = re.search(r"would you expect to find an? (.+?) in\?", user)
    if positive:
        return "positive", positive.group(1), rooms
    negative = re.search(r"least likely to be relevant for the (.+?)\?", user)
    return "negative", negative.group(1), rooms


def scripted_score(kind: str, obj: str, room_index: int) -> float:
    """The number the scripted model gives; tests recompute it to check the matrix."""
    base = (len(obj) * 7 + room_index * 3) % 11 / 10.0
    return round(base if kind == "positive" else 1.0 - base, 2)


def good_answer(body: dict[str, Any]) -> str:
    kind, obj, rooms = question_of(body)
    scores = {room: scripted_score(kind, obj, i) for i, room in enumerate(rooms)}
    return (
        f"Let me think step by step about the {obj}.\n1. It is a household object.\n"
        f"2. Some rooms suit it better than others.\n\nSCORES:\n{json.dumps(scores)}\n"
    )


@dataclass
class ScriptedServer:
    """``with ScriptedServer(responder) as server:`` serves on ``server.base_url``."""

    responder: Responder
    requests: list[dict[str, Any]] = field(default_factory=list)
    headers: list[dict[str, str]] = field(default_factory=list)

    def __enter__(self) -> ScriptedServer:
        owner = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                length = int(self.headers.get("Content-Length", "0"))
                body = json.loads(self.rfile.read(length))
                owner.requests.append(body)
                owner.headers.append(dict(self.headers))
                if self.path != "/v1/chat/completions":
                    status, reply = 404, {"error": {"message": f"no route {self.path}"}}
                else:
                    status, reply = owner.responder(body)
                if isinstance(reply, dict):
                    data, kind = json.dumps(reply).encode(), "application/json"
                else:
                    data, kind = reply.encode(), "text/plain"
                self.send_response(status)
                self.send_header("Content-Type", kind)
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def log_message(self, format: str, *args: Any) -> None:
                pass

        self._server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._server.daemon_threads = True
        self._thread = threading.Thread(
            target=self._server.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True
        )
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._server.shutdown()
        self._server.server_close()
        self._thread.join(timeout=5)

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self._server.server_address[1]}/v1"
