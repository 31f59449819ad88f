"""Builds an O2R matrix by asking a chat model the positive and negative question per object.

Consumes a vocabulary (objects and rooms, :mod:`lrognav.categories`), a :class:`CachedChat`
(model server + answer cache) and sampling parameters. For every object it asks the two
questions of :mod:`lrognav.knowledge.prompts`, parses the score block, and on a malformed answer
sends the parse error back in the same conversation, at most ``max_retries`` times. Produces an
:class:`~lrognav.knowledge.o2r.O2RMatrix` (positive, negative, score = positive - negative) whose
provenance records the prompts, model, base URL, date, sampling parameters and how many
attempts and requests each question took; or raises :class:`O2RBuildError` naming the question that
could not be answered.

Conversations are deterministic (same question, same error feedback), so every attempt is cached
under its own key and a rerun replays the whole build without a request.
"""

from __future__ import annotations

import datetime as _dt
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from lrognav import __version__
from lrognav.categories import vocabulary as _vocabulary
from lrognav.errors import LrognavError
from lrognav.knowledge.llm import CachedChat, ChatParams
from lrognav.knowledge.o2r import O2RMatrix
from lrognav.knowledge.prompts import (
    FORMAT_TEMPLATE,
    NEGATIVE_TEMPLATE,
    POSITIVE_TEMPLATE,
    QUESTION_KINDS,
    RETRY_TEMPLATE,
    SCORES_MARKER,
    SYSTEM_PROMPT,
    AnswerFormatError,
    QuestionKind,
    display_name,
    parse_scores,
    question_messages,
    retry_text,
)


class O2RBuildError(LrognavError, RuntimeError):
    """A question got no readable answer within the retry budget."""


@dataclass(frozen=True)
class Question:
    """One question as first sent: object, kind, chat messages."""

    obj: str
    kind: QuestionKind
    messages: list[dict[str, str]]


@dataclass(frozen=True)
class Answer:
    """A parsed answer: room -> score, how many attempts it took, how many came from the cache."""

    obj: str
    kind: QuestionKind
    scores: dict[str, float]
    attempts: int
    cached_attempts: int
    errors: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class Progress:
    """Reported once per object after both of its questions are answered."""

    index: int
    total: int
    obj: str
    positive: Answer
    negative: Answer


def questions(objects: Sequence[str], rooms: Sequence[str]) -> list[Question]:
    """Every question of a build, in asking order (per object: positive, then negative)."""
    return [
        Question(obj, kind, question_messages(kind, obj, rooms))
        for obj in objects
        for kind in QUESTION_KINDS
    ]


def ask(
    chat: CachedChat,
    question: Question,
    rooms: Sequence[str],
    params: ChatParams,
    max_retries: int = 3,
) -> Answer:
    """Ask one question until its answer parses, at most ``1 + max_retries`` times."""
    if max_retries < 0:
        raise ValueError(f"max_retries must be >= 0, got {max_retries}")
    messages = list(question.messages)
    errors: list[str] = []
    cached_attempts = 0
    for attempt in range(1, max_retries + 2):
        answer, cached = chat.complete(messages, params)
        cached_attempts += int(cached)
        try:
            scores = parse_scores(answer, rooms)
        except AnswerFormatError as exc:
            errors.append(str(exc))
            messages = [
                *messages,
                {"role": "assistant", "content": answer},
                {"role": "user", "content": retry_text(exc, rooms)},
            ]
            continue
        return Answer(question.obj, question.kind, scores, attempt, cached_attempts, errors)
    raise O2RBuildError(
        f"{question.kind} question about {question.obj!r}: no readable scores after "
        f"{max_retries + 1} attempts; last problem: {errors[-1]}"
    )


def build_matrix(
    chat: CachedChat,
    vocabulary: str,
    params: ChatParams,
    max_retries: int = 3,
    base_url: str = "",
    progress: Callable[[Progress], None] | None = None,
    objects: Sequence[str] | None = None,
) -> O2RMatrix:
    """Ask every question of ``vocabulary`` and assemble the matrix with its provenance.

    ``objects`` restricts the build to some objects of the vocabulary (the matrix then has
    ``vocabulary=None``, since it is not the whole vocabulary).
    """
    all_objects, rooms = _vocabulary(vocabulary)
    if objects is None:
        chosen = list(all_objects)
    else:
        unknown = [o for o in objects if o not in all_objects]
        if unknown:
            raise ValueError(
                f"objects {unknown} are not in the {vocabulary} vocabulary: {', '.join(all_objects)}"
            )
        chosen = list(objects)
    started = _dt.datetime.now(_dt.UTC)
    requests_before, hits_before = chat.requests_sent, chat.cache_hits
    positive = np.zeros((len(chosen), len(rooms)))
    negative = np.zeros((len(chosen), len(rooms)))
    attempts: dict[str, dict[str, int]] = {}
    retried: dict[str, dict[str, list[str]]] = {}
    for i, obj in enumerate(chosen):
        answers = {}
        for kind in QUESTION_KINDS:
            question = Question(obj, kind, question_messages(kind, obj, rooms))
            answers[kind] = ask(chat, question, rooms, params, max_retries)
        positive[i] = [answers["positive"].scores[r] for r in rooms]
        negative[i] = [answers["negative"].scores[r] for r in rooms]
        attempts[obj] = {kind: answers[kind].attempts for kind in QUESTION_KINDS}
        problems = {kind: answers[kind].errors for kind in QUESTION_KINDS if answers[kind].errors}
        if problems:
            retried[obj] = problems
        if progress is not None:
            progress(Progress(i + 1, len(chosen), obj, answers["positive"], answers["negative"]))
    provenance = {
        "source": "llm",
        "method": "LROGNav (Sun et al.): per object a positive and a negative chain-of-thought "
        "question over all rooms; score = positive - negative",
        "model": chat.model,
        "base_url": base_url,
        "date": started.isoformat(timespec="seconds"),
        "parameters": params.to_request(),
        "max_retries": max_retries,
        "prompts": {
            "system": SYSTEM_PROMPT,
            "positive": POSITIVE_TEMPLATE,
            "negative": NEGATIVE_TEMPLATE,
            "format_instructions": FORMAT_TEMPLATE,
            "retry": RETRY_TEMPLATE,
            "scores_marker": SCORES_MARKER,
        },
        "names_shown": {
            "objects": {o: display_name(o) for o in chosen},
            "rooms": {r: display_name(r) for r in rooms},
        },
        "attempts": attempts,
        "answer_errors": retried,
        "requests_sent": chat.requests_sent - requests_before,
        "answers_from_cache": chat.cache_hits - hits_before,
        "lrognav_version": __version__,
    }
    return O2RMatrix.from_positive_negative(
        chosen,
        rooms,
        positive,
        negative,
        provenance=provenance,
        vocabulary=vocabulary if list(chosen) == list(all_objects) else None,
    )
