"""A minimal OpenAI-compatible chat client over HTTP, and a JSONL cache of its answers.

Consumes a server that speaks ``POST {base_url}/chat/completions`` (OpenAI, vLLM, ollama's
``/v1``, llama.cpp server, ...): a model name, chat messages, sampling parameters and an optional
bearer key. Produces the answer text of the first choice, or one of the :class:`LLMError`
subclasses whose message names the URL and what went wrong (unreachable, HTTP status, timeout,
a body that is not a chat completion).

The cache is an append-only JSONL file, one answer per line, keyed by a hash of
(model, messages, parameters): a rerun of the same questions sends no request, and an interrupted
run resumes where it stopped. Standard library only (urllib), so it runs on a minimal install.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import http.client
import ipaddress
import json
import socket
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lrognav.errors import LrognavError

Message = Mapping[str, str]

# An error body is shown to the user; a whole HTML error page would drown the message.
_ERROR_BODY_CHARS = 300


class LLMError(LrognavError, RuntimeError):
    """The model server could not give an answer; the message says why."""


class LLMConnectionError(LLMError):
    """The server could not be reached or dropped the connection."""


class LLMTimeoutError(LLMError):
    """The server did not answer within the timeout."""


class LLMHTTPError(LLMError):
    """The server answered with an HTTP error status."""

    def __init__(self, message: str, status: int) -> None:
        super().__init__(message)
        self.status = status


class LLMResponseError(LLMError):
    """The server answered 200 with a body that is not an OpenAI chat completion."""


@dataclass(frozen=True)
class ChatParams:
    """Sampling parameters sent with every request (and part of the cache key)."""

    temperature: float = 0.0
    max_tokens: int | None = None

    def __post_init__(self) -> None:
        if not (0.0 <= self.temperature <= 2.0):
            raise ValueError(f"temperature {self.temperature} is outside [0, 2]")
        if self.max_tokens is not None and self.max_tokens <= 0:
            raise ValueError(f"max_tokens must be positive, got {self.max_tokens}")

    def to_request(self) -> dict[str, Any]:
        body: dict[str, Any] = {"temperature": self.temperature}
        if self.max_tokens is not None:
            body["max_tokens"] = self.max_tokens
        return body


def chat_completions_url(base_url: str) -> str:
    """``{base_url}/chat/completions``; ``base_url`` must be http(s)://host[:port][/path]."""
    parsed = urllib.parse.urlparse(base_url)
    if parsed.scheme not in ("http", "https") or not parsed.netloc:
        raise ValueError(
            f"base URL {base_url!r} is not an http(s) URL; expected e.g. http://127.0.0.1:11434/v1"
        )
    return base_url.rstrip("/") + "/chat/completions"


def _is_loopback(host: str | None) -> bool:
    if not host:
        return False
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _error_detail(body: bytes) -> str:
    text = body.decode("utf-8", errors="replace").strip()
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        return text[:_ERROR_BODY_CHARS]
    if isinstance(data, dict):
        error = data.get("error")
        if isinstance(error, dict) and isinstance(error.get("message"), str):
            return error["message"][:_ERROR_BODY_CHARS]
        if isinstance(error, str):
            return error[:_ERROR_BODY_CHARS]
    return text[:_ERROR_BODY_CHARS]


def _http_hint(status: int) -> str:
    if status in (401, 403):
        return " (check the API key: --api-key-env names the environment variable that holds it)"
    if status == 404:
        return " (check --base-url, which usually ends in /v1, and --model)"
    if status == 429:
        return " (rate limited: wait and rerun; answers so far are cached)"
    return ""


class ChatClient:
    """Sends chat completion requests to one server and model; counts the requests it sends.

    ``timeout_s`` bounds connecting and each wait for data, as urllib applies it.
    """

    def __init__(
        self,
        base_url: str,
        model: str,
        api_key: str | None = None,
        timeout_s: float = 120.0,
    ) -> None:
        if not model:
            raise ValueError("a model name is required")
        if timeout_s <= 0:
            raise ValueError(f"timeout must be positive, got {timeout_s} s")
        self.base_url = base_url
        self.url = chat_completions_url(base_url)
        self.model = model
        self.timeout_s = timeout_s
        self._api_key = api_key or None
        self.requests_sent = 0
        host = urllib.parse.urlparse(self.url).hostname
        # A server on this machine is never behind the environment's HTTP proxy.
        handlers = [urllib.request.ProxyHandler({})] if _is_loopback(host) else []
        self._opener = urllib.request.build_opener(*handlers)

    def complete(self, messages: Sequence[Message], params: ChatParams | None = None) -> str:
        """The answer text of the first choice for ``messages``."""
        params = params or ChatParams()
        body = {"model": self.model, "messages": [dict(m) for m in messages], "stream": False}
        body.update(params.to_request())
        headers = {"Content-Type": "application/json", "Accept": "application/json"}
        if self._api_key:
            headers["Authorization"] = f"Bearer {self._api_key}"
        request = urllib.request.Request(
            self.url, data=json.dumps(body).encode("utf-8"), headers=headers, method="POST"
        )
        self.requests_sent += 1
        try:
            with self._opener.open(request, timeout=self.timeout_s) as response:
                raw = response.read()
        except urllib.error.HTTPError as exc:
            detail = _error_detail(exc.read() if exc.fp else b"")
            raise LLMHTTPError(
                f"{self.url} answered HTTP {exc.code} {exc.reason}: {detail or '(empty body)'}"
                f"{_http_hint(exc.code)}",
                status=exc.code,
            ) from None
        except urllib.error.URLError as exc:
            reason = exc.reason
            if isinstance(reason, TimeoutError | socket.timeout):
                raise self._timeout() from None
            if isinstance(reason, ConnectionRefusedError):
                raise LLMConnectionError(
                    f"cannot reach {self.url}: connection refused (is the model server running, "
                    "and is --base-url right?)"
                ) from None
            if isinstance(reason, socket.gaierror):
                raise LLMConnectionError(
                    f"cannot reach {self.url}: unknown host ({reason.strerror or reason})"
                ) from None
            raise LLMConnectionError(f"cannot reach {self.url}: {reason}") from None
        except TimeoutError:
            raise self._timeout() from None
        except (http.client.HTTPException, ConnectionError) as exc:
            raise LLMConnectionError(
                f"{self.url} dropped the connection: {type(exc).__name__} {exc}"
            ) from None
        return self._answer_text(raw)

    def _timeout(self) -> LLMTimeoutError:
        return LLMTimeoutError(
            f"no answer from {self.url} within {self.timeout_s:g} s (a slow model may need a "
            "longer --timeout-s)"
        )

    def _answer_text(self, raw: bytes) -> str:
        try:
            data = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError):
            snippet = raw[:_ERROR_BODY_CHARS].decode("utf-8", errors="replace")
            raise LLMResponseError(
                f"{self.url} did not answer with JSON (is it an OpenAI-compatible server?): "
                f"{snippet!r}"
            ) from None
        try:
            choice = data["choices"][0]
            content = choice["message"]["content"]
        except (KeyError, IndexError, TypeError):
            raise LLMResponseError(
                f"{self.url} answered JSON without choices[0].message.content: "
                f"{json.dumps(data)[:_ERROR_BODY_CHARS]}"
            ) from None
        if not isinstance(content, str) or not content.strip():
            finish = choice.get("finish_reason") if isinstance(choice, dict) else None
            hint = " (cut off by max_tokens)" if finish == "length" else ""
            raise LLMResponseError(f"{self.url} answered with empty content{hint}")
        return content


def cache_key(model: str, messages: Sequence[Message], params: ChatParams) -> str:
    """SHA-256 of the canonical JSON of (model, messages, parameters)."""
    payload = {
        "model": model,
        "messages": [dict(m) for m in messages],
        "params": params.to_request(),
    }
    canonical = json.dumps(payload, sort_keys=True, ensure_ascii=False, separators=(",", ":"))
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()


class ResponseCache:
    """Raw answers in an append-only JSONL file; ``path=None`` keeps them in memory only.

    A line that does not decode (a run killed mid-write) is skipped and its number kept in
    ``skipped_lines``; its question is then simply asked again.
    """

    def __init__(self, path: str | Path | None) -> None:
        self.path = Path(path) if path is not None else None
        self._answers: dict[str, str] = {}
        self.skipped_lines: list[int] = []
        # A run killed mid-write leaves a last line without its newline; the next entry must
        # not be glued onto it.
        self._unterminated = False
        if self.path is not None and self.path.exists():
            self._read()

    def _read(self) -> None:
        assert self.path is not None
        with self.path.open(encoding="utf-8") as lines:
            for number, line in enumerate(lines, start=1):
                self._unterminated = not line.endswith("\n")
                if not line.strip():
                    continue
                try:
                    entry = json.loads(line)
                    self._answers[str(entry["key"])] = str(entry["response"])
                except (json.JSONDecodeError, KeyError, TypeError):
                    self.skipped_lines.append(number)

    def __len__(self) -> int:
        return len(self._answers)

    def get(self, key: str) -> str | None:
        return self._answers.get(key)

    def put(
        self,
        key: str,
        model: str,
        messages: Sequence[Message],
        params: ChatParams,
        response: str,
    ) -> None:
        self._answers[key] = response
        if self.path is None:
            return
        entry = {
            "key": key,
            "model": model,
            "params": params.to_request(),
            "messages": [dict(m) for m in messages],
            "response": response,
            "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        }
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # One flushed line per answer: a crash loses at most the answer being written.
        with self.path.open("a", encoding="utf-8") as out:
            if self._unterminated:
                out.write("\n")
                self._unterminated = False
            out.write(json.dumps(entry, ensure_ascii=False) + "\n")
            out.flush()


class CachedChat:
    """A :class:`ChatClient` behind a :class:`ResponseCache`; counts hits and requests."""

    def __init__(self, client: ChatClient, cache: ResponseCache | None = None) -> None:
        self.client = client
        self.cache = cache if cache is not None else ResponseCache(None)
        self.cache_hits = 0

    @property
    def model(self) -> str:
        return self.client.model

    @property
    def requests_sent(self) -> int:
        return self.client.requests_sent

    def complete(self, messages: Sequence[Message], params: ChatParams) -> tuple[str, bool]:
        """(answer, came from the cache)."""
        key = cache_key(self.client.model, messages, params)
        cached = self.cache.get(key)
        if cached is not None:
            self.cache_hits += 1
            return cached, True
        answer = self.client.complete(messages, params)
        self.cache.put(key, self.client.model, messages, params, answer)
        return answer, False
