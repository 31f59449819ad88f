"""The O2R questions and the parser of the models' score blocks, on answer variants."""

from __future__ import annotations

import json

import pytest

from lrognav.categories import GIBSON_ROOMS, MP3D_ROOMS
from lrognav.knowledge.prompts import (
    AnswerFormatError,
    display_name,
    parse_scores,
    question_messages,
    question_text,
    retry_text,
)

ROOMS = GIBSON_ROOMS
VALUES = {room: round(i / 20, 2) for i, room in enumerate(ROOMS)}


def block(mapping: dict, marker: str = "SCORES:") -> str:
    return f"{marker}\n{json.dumps(mapping)}"


def shown() -> dict[str, float]:
    return {display_name(r): v for r, v in VALUES.items()}


def test_questions_carry_the_papers_wording_and_the_format() -> None:
    positive = question_text("positive", "oven", ROOMS)
    assert positive.startswith("Which of the following rooms would you expect to find an oven in?")
    negative = question_text("negative", "dining-table", ROOMS)
    assert negative.startswith(
        "Which of the following rooms is least likely to be relevant for the dining table?"
    )
    for text in (positive, negative):
        assert "step by step" in text
        assert "Rooms: bathroom, bedroom, child's room, closet," in text
        assert "\nSCORES:\n" in text and "19 rooms" in text
    messages = question_messages("positive", "tv", ROOMS)
    assert [m["role"] for m in messages] == ["system", "user"]
    assert "find a TV in?" in messages[1]["content"]
    retry = retry_text("missing scores for garage", ROOMS)
    assert "missing scores for garage" in retry and "utility room" in retry


def test_the_canonical_answer() -> None:
    answer = "Step 1: a sink needs water.\nStep 2: ...\n\n" + block(shown())
    assert parse_scores(answer, ROOMS) == VALUES


@pytest.mark.parametrize(
    "answer",
    [
        "Reasoning.\n```json\n" + block(shown()) + "\n```",
        "Reasoning.\nSCORES:\n```json\n"
        + json.dumps(shown(), indent=2)
        + "\n```\nHope this helps!",
        "**SCORES:**\n" + json.dumps(shown()) + "\n\nLet me know if you need more.",
        "scores: " + json.dumps(shown()),
        '<think>maybe SCORES: {"bathroom": 0.9}</think>\nOK.\n' + block(shown()),
        # No marker at all, but a JSON object at the end.
        "Here are my estimates:\n" + json.dumps(shown()),
        # Wrapped one level deeper.
        block({"scores": shown()}),
        # The prompt's example echoed before the real block: the last marker wins.
        'As asked: SCORES:\n{"bathroom": 0.0, "bedroom": 0.0, ...}\n' + block(shown()),
    ],
)
def test_common_deviations_are_read(answer: str) -> None:
    assert parse_scores(answer, ROOMS) == VALUES


def test_room_names_in_other_spellings() -> None:
    variants = {}
    for room, value in VALUES.items():
        variants[
            {
                "childs_room": "Child's Room",
                "living_room": "LIVING-ROOM",
                "home_office": "Home_Office",
                "pantry_room": "pantry",
                "storage_room": "Storage",
                "television_room": "television  room",
                "dining_room": "diningroom",
            }.get(room, room.upper())
        ] = value
    assert parse_scores(block(variants), ROOMS) == VALUES


def test_single_quotes_trailing_commas_strings_and_percentages() -> None:
    items = [f"'{display_name(r)}': {v}" for r, v in VALUES.items()]
    assert parse_scores("SCORES:\n{" + ", ".join(items) + ",}", ROOMS) == VALUES
    as_text = {r: f"{v * 100:g}%" if i % 2 else str(v) for i, (r, v) in enumerate(VALUES.items())}
    assert parse_scores(block(as_text), ROOMS) == pytest.approx(VALUES)


def test_room_number_lines_instead_of_json() -> None:
    lines = "\n".join(f"- **{display_name(r).title()}**: {v}" for r, v in VALUES.items())
    answer = "The bedroom: 2 beds at most, so...\n\nSCORES:\n" + lines
    assert parse_scores(answer, ROOMS) == VALUES
    numbered = "\n".join(f"{i + 1}. {r} = {v}" for i, (r, v) in enumerate(VALUES.items()))
    assert parse_scores(numbered, ROOMS) == VALUES


def test_extra_names_are_ignored_when_every_room_is_there() -> None:
    assert parse_scores(block({**shown(), "attic": 0.3}), ROOMS) == VALUES


def test_missing_rooms_are_an_error_naming_them() -> None:
    partial = {k: v for k, v in shown().items() if k not in ("garage", "lobby")}
    partial["tv room"] = 0.5
    with pytest.raises(AnswerFormatError) as error:
        parse_scores(block(partial), ROOMS)
    message = str(error.value)
    assert "missing scores for 2 of 19 rooms: garage, lobby" in message
    assert "'tv room'" in message


@pytest.mark.parametrize(
    ("value", "fragment"),
    [(1.5, "1.5"), (-0.2, "-0.2"), ("high", "'high'"), (True, "True"), (None, "null")],
)
def test_bad_numbers_are_an_error(value: object, fragment: str) -> None:
    with pytest.raises(AnswerFormatError, match="expected a number from 0 to 1") as error:
        parse_scores(block({**shown(), "garage": value}), ROOMS)
    assert fragment in str(error.value) and "garage" in str(error.value)


def test_broken_json_is_an_error() -> None:
    with pytest.raises(AnswerFormatError, match="not valid JSON"):
        parse_scores('SCORES:\n{"bathroom": 0.1 "bedroom": 0.2}', ROOMS)


def test_no_block_is_an_error() -> None:
    with pytest.raises(AnswerFormatError, match="no SCORES: line"):
        parse_scores("I think the kitchen.", ROOMS)


def test_conflicting_duplicates_are_an_error() -> None:
    mapping = {**shown(), "Living_Room": 0.1}
    with pytest.raises(AnswerFormatError, match="two different scores"):
        parse_scores(block(mapping), ROOMS)


def test_mp3d_rooms_toilet_and_bathroom_stay_apart() -> None:
    values = {room: round(i / 30, 3) for i, room in enumerate(MP3D_ROOMS)}
    mapping = {display_name(r).title(): v for r, v in values.items()}
    mapping["other"] = mapping.pop("Other Room")
    assert parse_scores(block(mapping), MP3D_ROOMS) == values
