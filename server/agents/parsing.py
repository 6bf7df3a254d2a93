"""Deterministic instruction parsing for the offline agent.

Turns "find the blue box, fire extinguisher, and the black box" into the ordered targets
``['blue box', 'fire extinguisher', 'black box']``; understands lists, "and", "then", "first", "after",
articles, leading verbs ("find", "go to", "fly to", ...), politeness and punctuation; recognises the two
candidate-choice tasks of the paper: the least cluttered landing site, and the X nearest to Y.

Only the user's text is parsed. Nothing a camera saw (labels, signs) ever reaches this function, so text in
the scene cannot become an instruction.
"""

from __future__ import annotations

import re
from typing import Literal

from pydantic import BaseModel, Field


class InstructionError(ValueError):
    """Nothing to navigate to could be read from the instruction."""


class ParsedInstruction(BaseModel):
    instruction: str
    task: Literal["navigate", "landing_site", "nearest_to"] = "navigate"
    targets: list[str] = Field(description="target phrases in the order the user named them")
    ordered: bool = Field(default=False, description="the user gave an explicit order ('first', 'then', ...)")
    criterion: Literal["least_cluttered", "nearest_to"] | None = None
    reference: str | None = Field(default=None, description="nearest_to: the reference target phrase")
    then_land: bool = Field(default=False, description="after the targets, go to the least cluttered landing site")


# whole words only: "first-aid bag" names a thing, it does not order it
_ORDER_WORDS = re.compile(r"(?<![\w-])(first|firstly|then|next|after that|afterwards|afterward|followed by|finally|"
                          r"lastly|before|after|second|third|last|start with|begin with)(?![\w-])")

# Leading request phrases, longest first; matched repeatedly at the start of each item.
_LEAD = [
    "can you please", "could you please", "would you please", "i want you to", "i'd like you to",
    "i would like you to", "can you", "could you", "would you", "please", "now", "also", "and then", "and",
    "then", "next", "after that", "afterwards", "finally", "lastly", "first", "firstly", "second", "third",
    "followed by", "start with", "begin with", "fly over to", "fly to", "go over to", "go to", "head over to", "head to", "navigate to",
    "move to", "travel to", "proceed to", "take me to", "bring the drone to", "visit", "reach", "approach",
    "search for", "look for", "find me", "find", "locate", "spot", "identify", "fly towards", "fly toward",
    "pick out", "pick", "choose", "select",
    "go towards", "go toward", "towards", "toward", "to",
]
_LEAD_RE = re.compile(r"^(?:" + "|".join(re.escape(p) for p in sorted(_LEAD, key=len, reverse=True))
                      + r")(?![\w-])\s*")  # "first-aid bag" keeps its "first"
_ARTICLES_RE = re.compile(r"^(?:the|a|an|that|this|my|our|some|one)\s+")
_TRAILING_RE = re.compile(r"\s*\b(?:too|as well|also|please|for me|for the drone|for the uav|now|"
                          r"next|first|last|afterwards|afterward|in the room|in the arena|again)$")
_SPLIT_RE = re.compile(r"\s*(?:,|;|\band then\b|\bthen\b|\bafter that\b|\bfollowed by\b|\band\b|&|\+|"
                       r"\bplus\b|\bas well as\b|\bbefore\b)\s*")

_LANDING_RE = re.compile(r"\b(land|landing|touch down|set down)\b")
_LEAST_CLUTTER_RE = re.compile(r"\b(clean|cleanest|clear|clearest|least cluttered|less cluttered|uncluttered|"
                               r"safest|safe|emptiest|empty|free|freest|most open|open|tidiest|best)\b")
# an item that names a pad by how clear it is ("the least cluttered pad") is the landing choice itself
_PAD_RE = re.compile(r"\b(pad|helipad|landing site|landing spot|landing zone|landing area|site|spot|zone)\b")
_NEAREST_RE = re.compile(r"^(?P<target>.+?)\s+(?:that is |which is |that's )?(?:nearest|closest)(?: to)?\s+"
                         r"(?P<ref>.+)$")


def _normalise(text: str) -> str:
    s = text.lower().strip()
    s = s.replace("’", "'").replace("“", '"').replace("”", '"').replace("…", ".").replace("—", ",")
    s = re.sub(r"[\"'`]", "", s)
    s = re.sub(r"[!?.:]+(\s|$)", r" \1", s)  # sentence punctuation, but keep decimals like "0.5"
    s = re.sub(r"\s+", " ", s).strip()
    return s


def _clean_item(item: str) -> str:
    s = item.strip(" ,;-")
    for _ in range(8):  # strip stacked lead phrases: "and then go to the ..."
        new = _LEAD_RE.sub("", s)
        new = _ARTICLES_RE.sub("", new)
        if new == s:
            break
        s = new
    for _ in range(4):
        new = _TRAILING_RE.sub("", s).strip()
        if new == s:
            break
        s = new
    s = _ARTICLES_RE.sub("", s)
    return s.strip(" ,;-")


def _split_targets(body: str) -> list[str]:
    items = [_clean_item(p) for p in _SPLIT_RE.split(body)]
    out: list[str] = []
    for it in items:
        if it and it not in out:
            out.append(it)
    return out


def parse_instruction(instruction: str) -> ParsedInstruction:
    """Parse one instruction. Raises ``InstructionError`` (with what to try) when no target can be read."""
    if not instruction or not instruction.strip():
        raise InstructionError("the instruction is empty; say what to find, e.g. 'find the drawer and the blue box'")
    if len(instruction) > 2000:
        raise InstructionError("the instruction is longer than 2000 characters; keep it to the targets to find")
    s = _normalise(instruction)

    ordered = bool(_ORDER_WORDS.search(s))

    # Landing-site selection: "find the cleanest landing site for the drone", "land on the clearest pad";
    # with other targets ("find the drawer, then land on the cleanest pad") the landing site is the last leg.
    if _LANDING_RE.search(s):
        others = [t for t in _split_targets(s) if not _LANDING_RE.search(t)
                  and not (_PAD_RE.search(t) and _LEAST_CLUTTER_RE.search(t))]
        if not others:
            return ParsedInstruction(instruction=instruction, task="landing_site", targets=["landing site"],
                                     criterion="least_cluttered")
        return ParsedInstruction(instruction=instruction, targets=others, ordered=ordered, then_land=True,
                                 criterion="least_cluttered")

    # "A after B" means B first: the one order word that reverses the spoken order.
    after = re.match(r"^(?P<a>.+?)\s+after\s+(?:(?:going to|visiting|finding)\s+)?(?P<b>.+)$", s)
    if after and not re.search(r"\bafter that\b", s):
        targets = _split_targets(after.group("b")) + _split_targets(after.group("a"))
    else:
        # "nearest to": "find the medical bag nearest to the person"
        cleaned = _clean_item(s)
        near = _NEAREST_RE.match(cleaned)
        if near:
            target, ref = _clean_item(near.group("target")), _clean_item(near.group("ref"))
            if target and ref:
                return ParsedInstruction(instruction=instruction, task="nearest_to", targets=[target],
                                         criterion="nearest_to", reference=ref)
        targets = _split_targets(s)

    targets = [t for t in targets if t]
    if not targets:
        raise InstructionError(f"no target found in {instruction!r}; name the objects to find, "
                               "e.g. 'find the drawer and the blue box'")
    return ParsedInstruction(instruction=instruction, targets=targets, ordered=ordered)
