"""Which drones an instruction speaks to: "drone 2, find the blue box", "both drones, ...", "the fleet: ...".

Read from the user's text only, before any agent runs, so the server can queue the mission on those drones'
leases. A drone is named by its id as ``GET /drones`` lists it: "drone1", "drone 1", "Drone-1" all mean
``drone1``; several may be named ("drone0 and drone2, ..."). "both drones", "all drones", "every drone", "the
fleet", "all of you" mean every drone. The address is taken off the front of the instruction (a leading
"drone 1, ..." or "drone 1: ..."), or off its end as "with drone 1" / "using both drones" / "with the fleet"; what
the agent gets is the instruction without it. A lab's own ids ("alpha, find the drawer") are names too.
"""

from __future__ import annotations

import re

from pydantic import BaseModel, Field

_NUMBERED = r"drone[\s_-]?\d{1,3}"  # "drone 1", "Drone-1": drone1
_ALL = r"(?:both drones|all (?:the )?drones|all of you|every drone|each drone|the (?:whole )?fleet|the drones)"


def _patterns(known: list[str]) -> tuple[re.Pattern, re.Pattern]:
    """The leading address and the trailing "with ..." of an instruction to a fleet with ``known`` ids (a lab's
    ids are its own words, "alpha", "cf2"; ids such as drone1 also answer to "drone 1")."""
    own = [re.escape(d) for d in sorted(known, key=len, reverse=True) if not re.fullmatch(r"drone\d{1,3}", d)]
    one = "|".join([*own, _NUMBERED])
    who = rf"{_ALL}|(?:{one})(?:\s*(?:,|and|&)\s*(?:{one}))*"
    leading = re.compile(rf"^\s*(?:hey\s+)?(?P<who>{who})\s*[,:;]\s*", re.IGNORECASE)
    # only at the end ("find the blue box with drone 1"): "the box with the drone 1 sticker" names no drone
    trailing = re.compile(rf"\s*,?\s*\b(?:with|using|by)\s+(?P<who>{who})\s*(?P<end>[.!]?)\s*$", re.IGNORECASE)
    return leading, trailing


class AddressError(ValueError):
    """The instruction names a drone this server does not fly."""


class Address(BaseModel):
    drones: list[str] | None = Field(description="the drones named, in id order; None: none named")
    everyone: bool = Field(default=False, description="the whole fleet was asked for")
    instruction: str = Field(description="the instruction without its address")


def _named(who: str, known: list[str]) -> tuple[list[str], bool]:
    if re.fullmatch(_ALL, who.strip(), re.IGNORECASE):
        return list(known), True
    by_word = {d.lower(): d for d in known}
    wanted = []
    for part in re.split(r"\s*(?:,|\band\b|&)\s*", who.strip(), flags=re.IGNORECASE):
        numbered = re.fullmatch(r"drone[\s_-]?(\d{1,3})", part, re.IGNORECASE)
        wanted.append(by_word.get(part.lower()) or (f"drone{int(numbered.group(1))}" if numbered else part))
    unknown = [d for d in wanted if d not in known]
    if unknown:
        raise AddressError(f"no drone {', '.join(unknown)} here; this server flies {', '.join(known)}")
    return sorted(set(wanted), key=known.index), False


def parse_address(instruction: str, known: list[str]) -> Address:
    """The drones ``instruction`` addresses among ``known`` ids, and the instruction without the address."""
    leading, trailing = _patterns(known)
    for pattern in (leading, trailing):
        m = pattern.search(instruction)
        if m is None:
            continue
        drones, everyone = _named(m.group("who"), known)
        tail = m.group("end") if pattern is trailing else instruction[m.end():]
        rest = (instruction[:m.start()] + tail).strip()
        rest = re.sub(r"\s+([,.;!?])", r"\1", re.sub(r"\s{2,}", " ", rest))
        return Address(drones=drones, everyone=everyone, instruction=rest or instruction)
    return Address(drones=None, instruction=instruction)
