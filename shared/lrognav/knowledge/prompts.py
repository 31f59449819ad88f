"""The positive and negative O2R questions, and the parser of the model's score block.

Consumes an object name, the room names of a vocabulary and, later, the model's answer text.
Produces the chat messages of one question (the paper's two chain-of-thought questions: "Which of
the following rooms would you expect to find a {object} in?" and "Which of the following rooms is
least likely to be relevant for the {object}?", each asking for step-by-step reasoning and then a
machine-readable block), and from an answer a score in [0, 1] for every room, or an
:class:`AnswerFormatError` whose message is fit to be sent back to the model.

The block is the line ``SCORES:`` followed by one JSON object from room name to number. The parser
also accepts the usual deviations: markdown code fences or bold markers, text after the block,
``<think>`` sections, single quotes and trailing commas, ``room: number`` lines instead of JSON,
numbers as strings or percentages, and room names that differ in case, spaces, underscores,
hyphens, apostrophes or a missing trailing "room". A missing room is an error (the caller retries).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from typing import Any, Literal

from lrognav.errors import LrognavError
from lrognav.knowledge.o2r import normalize_name

QuestionKind = Literal["positive", "negative"]
QUESTION_KINDS: tuple[QuestionKind, ...] = ("positive", "negative")

SCORES_MARKER = "SCORES:"

SYSTEM_PROMPT = (
    "You are an expert on homes and on where household objects are usually found. You answer "
    "questions about objects and rooms by reasoning step by step, and you always end your answer "
    "with the machine-readable block the question asks for."
)

POSITIVE_TEMPLATE = (
    "Which of the following rooms would you expect to find {a_object} in?\n"
    "\n"
    "Rooms: {room_list}\n"
    "\n"
    "Think step by step: what {a_object} is used for, who uses it, and where in a home people "
    "usually keep or use it. Then rate every room with the probability, from 0 to 1, that you "
    "would find {a_object} in it (1 = almost certainly there, 0 = practically never there).\n"
    "\n"
    "{format_instructions}"
)

NEGATIVE_TEMPLATE = (
    "Which of the following rooms is least likely to be relevant for the {object}?\n"
    "\n"
    "Rooms: {room_list}\n"
    "\n"
    "Think step by step: what the {object} is used for, and in which rooms it would be out of "
    "place or useless. Then rate every room from 0 to 1 by how unlikely it is to be relevant for "
    "the {object} (1 = least likely to be relevant, you would practically never find it there; "
    "0 = clearly relevant, it is normally there).\n"
    "\n"
    "{format_instructions}"
)

FORMAT_TEMPLATE = (
    "End your answer with a line that reads exactly\n"
    f"{SCORES_MARKER}\n"
    "followed by one JSON object that maps each of the {n_rooms} rooms above, spelled as listed, "
    "to a number between 0 and 1, like this:\n"
    f"{SCORES_MARKER}\n"
    '{{"{first_room}": 0.0, "{second_room}": 0.0, ...}}\n'
    "Write nothing after the JSON object."
)

RETRY_TEMPLATE = (
    "I could not read the scores in your answer: {error}\n"
    "Please answer again and end with the line {marker} followed by one JSON object that gives a "
    "number between 0 and 1 for each of these {n_rooms} rooms, spelled exactly so: {room_list}."
)


class AnswerFormatError(LrognavError, ValueError):
    """The answer has no readable score block; the message says what to fix."""


# Vocabulary names that are identifiers rather than words; the parser maps both spellings back.
_DISPLAY_NAMES = {"childs_room": "child's room", "tv": "TV", "tv_monitor": "TV monitor"}


def display_name(name: str) -> str:
    """A vocabulary name as a person writes it: ``living_room`` -> ``living room``."""
    if name in _DISPLAY_NAMES:
        return _DISPLAY_NAMES[name]
    return re.sub(r"\s+", " ", name.replace("_", " ").replace("-", " ")).strip()


def with_article(noun: str) -> str:
    return f"{'an' if noun[:1].lower() in 'aeiou' else 'a'} {noun}"


def room_list(rooms: Sequence[str]) -> str:
    return ", ".join(display_name(r) for r in rooms)


def question_text(kind: QuestionKind, obj: str, rooms: Sequence[str]) -> str:
    """The user message of the positive or negative question about ``obj``."""
    if kind not in QUESTION_KINDS:
        raise ValueError(f"unknown question kind {kind!r}; expected positive or negative")
    if len(rooms) < 2:
        raise ValueError("a question needs at least two rooms")
    shown = [display_name(r) for r in rooms]
    format_instructions = FORMAT_TEMPLATE.format(
        n_rooms=len(rooms), first_room=shown[0], second_room=shown[1]
    )
    template = POSITIVE_TEMPLATE if kind == "positive" else NEGATIVE_TEMPLATE
    noun = display_name(obj)
    return template.format(
        object=noun,
        a_object=with_article(noun),
        room_list=", ".join(shown),
        format_instructions=format_instructions,
    )


def question_messages(kind: QuestionKind, obj: str, rooms: Sequence[str]) -> list[dict[str, str]]:
    """System and user messages of one question."""
    return [
        {"role": "system", "content": SYSTEM_PROMPT},
        {"role": "user", "content": question_text(kind, obj, rooms)},
    ]


def retry_text(error: AnswerFormatError | str, rooms: Sequence[str]) -> str:
    """The user message that sends a parse error back to the model."""
    return RETRY_TEMPLATE.format(
        error=str(error), marker=SCORES_MARKER, n_rooms=len(rooms), room_list=room_list(rooms)
    )


# ---- parsing -------------------------------------------------------------------------------


def _squash(name: str) -> str:
    return normalize_name(name).replace(" ", "")


def _room_keys(rooms: Sequence[str]) -> dict[str, str]:
    """Squashed spelling -> room, including "pantry" for "pantry_room" when unambiguous."""
    keys = {_squash(r): r for r in rooms}
    if len(keys) != len(rooms):
        raise ValueError(f"room names collide after normalisation: {list(rooms)}")
    stems: dict[str, list[str]] = {}
    for room in rooms:
        words = normalize_name(room).split()
        if len(words) > 1 and words[-1] == "room":
            stems.setdefault("".join(words[:-1]), []).append(room)
    for stem, owners in stems.items():
        if len(owners) == 1 and stem not in keys:
            keys[stem] = owners[0]
    return keys


_THINK = re.compile(r"<think>.*?</think>", re.DOTALL | re.IGNORECASE)
_MARKER = re.compile(r"scores\s*[:\uff1a]", re.IGNORECASE)
_FENCE = re.compile(r"```[a-zA-Z]*")
_TRAILING_COMMA = re.compile(r",\s*([}\]])")
# A Python-style 'string'; an apostrophe followed by a letter (child's) stays inside it.
_SINGLE_QUOTED = re.compile(r"(?<=[{,:\s])'((?:[^'\n]|'(?=\w))*)'")
_PAIR_LINE = re.compile(
    r"""^[\s>*#\-\d.)]*["'`*_]*([a-z][a-z0-9 '\u2019_/\-]*?)["'`*_]*\s*[:=]\s*["'`*_]*"""
    r"""(-?\d+(?:\.\d+)?|-?\.\d+)\s*(%?)""",
    re.IGNORECASE | re.MULTILINE,
)


def _balanced_objects(text: str) -> list[str]:
    """Top-level ``{...}`` spans of ``text``, in order; braces inside strings do not count."""
    spans = []
    depth = 0
    start = -1
    quote: str | None = None
    escaped = False
    for i, ch in enumerate(text):
        if quote:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == quote:
                quote = None
            continue
        if ch == '"' and depth > 0:
            quote = ch
        elif ch == "{":
            if depth == 0:
                start = i
            depth += 1
        elif ch == "}" and depth > 0:
            depth -= 1
            if depth == 0:
                spans.append(text[start : i + 1])
    return spans


def _decode_object(span: str) -> dict[str, Any]:
    """A JSON object, forgiving single quotes and trailing commas; raises AnswerFormatError."""
    attempts = [span, _TRAILING_COMMA.sub(r"\1", span)]
    if '"' not in span:
        double = _SINGLE_QUOTED.sub(lambda m: json.dumps(m.group(1)), span)
        attempts.append(_TRAILING_COMMA.sub(r"\1", double))
    first_error: json.JSONDecodeError | None = None
    for candidate in attempts:
        try:
            value = json.loads(candidate)
        except json.JSONDecodeError as exc:
            first_error = first_error or exc
            continue
        if isinstance(value, dict):
            return value
        raise AnswerFormatError("the block after SCORES: is not a JSON object")
    raise AnswerFormatError(
        f"the JSON object after {SCORES_MARKER} is not valid JSON ({first_error})"
    )


def _unwrap(value: dict[str, Any]) -> dict[str, Any]:
    # {"scores": {...}} or {"rooms": {...}}: the model wrapped the mapping in one more object.
    if len(value) == 1:
        (inner,) = value.values()
        if isinstance(inner, dict):
            return inner
    return value


def _number(value: Any, room: str) -> float:
    if isinstance(value, bool):
        raise AnswerFormatError(f"score for {room!r} is {value!r}, expected a number from 0 to 1")
    if isinstance(value, int | float):
        number = float(value)
    elif isinstance(value, str):
        text = value.strip()
        try:
            number = float(text[:-1]) / 100.0 if text.endswith("%") else float(text)
        except ValueError:
            raise AnswerFormatError(
                f"score for {room!r} is {value!r}, expected a number from 0 to 1"
            ) from None
    else:
        raise AnswerFormatError(
            f"score for {room!r} is {json.dumps(value)}, expected a number from 0 to 1"
        )
    if not math.isfinite(number) or not (0.0 <= number <= 1.0):
        raise AnswerFormatError(f"score for {room!r} is {value!r}, expected a number from 0 to 1")
    return number


def _pairs_from_lines(text: str) -> list[tuple[str, Any]]:
    pairs = []
    for match in _PAIR_LINE.finditer(text):
        name, number, percent = match.group(1).strip(), match.group(2), match.group(3)
        pairs.append((name, f"{number}%" if percent else number))
    return pairs


def _candidate_regions(text: str) -> list[tuple[str, bool]]:
    """(region, follows a marker): after each SCORES: marker, last first; then the whole answer."""
    starts = [m.end() for m in _MARKER.finditer(text)]
    return [(text[s:], True) for s in reversed(starts)] + [(text, False)]


def parse_scores(answer: str, rooms: Sequence[str]) -> dict[str, float]:
    """Room -> score in [0, 1] for every room, in ``rooms`` order; raises AnswerFormatError."""
    keys = _room_keys(rooms)
    text = _FENCE.sub("", _THINK.sub("", answer))
    first_error: AnswerFormatError | None = None
    for region, after_marker in _candidate_regions(text):
        spans = _balanced_objects(region)
        # After a marker the first object is the block; without one, the last object is.
        ordered = spans if after_marker else list(reversed(spans))
        errors: list[AnswerFormatError] = []
        for span in ordered:
            try:
                pairs = list(_unwrap(_decode_object(span)).items())
                return _match_rooms(pairs, rooms, keys, last_wins=False)
            except AnswerFormatError as exc:
                errors.append(exc)
        if not spans:
            pairs = _pairs_from_lines(region)
            if pairs:
                try:
                    # Plain lines: reasoning may name a room before the final list does.
                    return _match_rooms(pairs, rooms, keys, last_wins=True)
                except AnswerFormatError as exc:
                    errors.append(exc)
        if errors and first_error is None:
            first_error = errors[0]
    if first_error is not None:
        raise first_error
    raise AnswerFormatError(
        f"no {SCORES_MARKER} line followed by a JSON object of room scores was found"
    )


def _match_rooms(
    pairs: list[tuple[str, Any]],
    rooms: Sequence[str],
    keys: dict[str, str],
    last_wins: bool,
) -> dict[str, float]:
    found: dict[str, float] = {}
    invalid: dict[str, AnswerFormatError] = {}
    unknown: list[str] = []
    for name, value in pairs:
        room = keys.get(_squash(str(name)))
        if room is None:
            unknown.append(str(name))
            continue
        try:
            number = _number(value, display_name(room))
        except AnswerFormatError as exc:
            if not last_wins:
                raise
            # "bedroom: 2 beds" in the reasoning must not hide a valid score later on.
            invalid.setdefault(room, exc)
            continue
        if room in found and not last_wins and not math.isclose(found[room], number):
            raise AnswerFormatError(
                f"room {display_name(room)!r} has two different scores "
                f"({found[room]:g} and {number:g})"
            )
        found[room] = number
    missing = [r for r in rooms if r not in found]
    for room in missing:
        if room in invalid:
            raise invalid[room]
    if missing:
        message = f"missing scores for {len(missing)} of {len(rooms)} rooms: " + ", ".join(
            display_name(r) for r in missing
        )
        if unknown:
            message += "; names that are not in the room list: " + ", ".join(
                repr(u) for u in unknown
            )
        raise AnswerFormatError(message)
    return {room: found[room] for room in rooms}
