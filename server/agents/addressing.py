"""Which drones an instruction speaks to: "drone 2, find the blue box", "both drones, ...", "the fleet: ...".

Read from the user's text only, before any agent runs, so the server can queue the mission on those drones'
leases. A drone is named by its id as ``GET /drones`` lists it: "drone1", "drone 1", "Drone-1" all mean
``drone1``; several may be named ("drone0 and drone2, ..."). "both drones", "all drones", "every drone", "the
fleet", "all of you" mean every drone. The address is taken off the front of the instruction (a leading
"drone 1, ..." or "drone 1: ..."), or read anywhere as "with drone 1" / "using both drones" / "with the fleet";
what the agent gets is the instruction without it.
"""

from __future__ import annotations

import re

from pydantic import BaseModel, Field

_ID = r"drone[\s_-]?(\d{1,3})"
_ALL = r"(?:both drones|all (?:the )?drones|all of you|every drone|each drone|the (?:whole )?fleet|the drones)"
_ONE_OR_MORE = rf"{_ID}(?:\s*(?:,|and|&)\s*{_ID})*"
_LEADING = re.compile(rf"^\s*(?:hey\s+)?(?P<who>{_ALL}|{_ONE_OR_MORE})\s*[,:;]\s*", re.IGNORECASE)
_WITH = re.compile(rf"\s*,?\s*\b(?:with|using|by)\s+(?P<who>{_ALL}|{_ONE_OR_MORE})\b", re.IGNORECASE)


class AddressError(ValueError):
    """The instruction names a drone this server does not fly."""


class Address(BaseModel):
    drones: list[str] | None = Field(description="the drones named, in id order; None: none named")
    everyone: bool = Field(default=False, description="the whole fleet was asked for")
    instruction: str = Field(description="the instruction without its address")


def _named(who: str, known: list[str]) -> tuple[list[str], bool]:
    if re.fullmatch(_ALL, who.strip(), re.IGNORECASE):
        return list(known), True
    wanted = [f"drone{int(n)}" for n in re.findall(r"(\d{1,3})", who)]
    unknown = [d for d in wanted if d not in known]
    if unknown:
        raise AddressError(f"no drone {', '.join(unknown)} here; this server flies {', '.join(known)}")
    return sorted(set(wanted), key=known.index), False


def parse_address(instruction: str, known: list[str]) -> Address:
    """The drones ``instruction`` addresses among ``known`` ids, and the instruction without the address."""
    for pattern in (_LEADING, _WITH):
        m = pattern.search(instruction)
        if m is None:
            continue
        drones, everyone = _named(m.group("who"), known)
        rest = (instruction[:m.start()] + (" " if pattern is _WITH else "") + instruction[m.end():]).strip()
        rest = re.sub(r"\s+([,.;!?])", r"\1", re.sub(r"\s{2,}", " ", rest))
        return Address(drones=drones, everyone=everyone, instruction=rest or instruction)
    return Address(drones=None, instruction=instruction)
