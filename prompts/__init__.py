"""Prompts of the agents, as plain files loaded at run time (edit a file, restart, no code change).

- ``system.md``: the system prompt of the Claude agent (role, safety, how to read camera text).
- ``tool_guidance.md``: how to chain the tools; also served as the MCP server's ``instructions``.
"""

from __future__ import annotations

from pathlib import Path

PROMPTS_DIR = Path(__file__).resolve().parent


def load_prompt(name: str, directory: Path | None = None) -> str:
    """The text of ``<name>.md`` in ``directory`` (default: this package). Read on every call, never cached."""
    path = (directory or PROMPTS_DIR) / f"{name}.md"
    try:
        return path.read_text(encoding="utf-8").strip()
    except FileNotFoundError:
        known = sorted(p.stem for p in (directory or PROMPTS_DIR).glob("*.md"))
        raise FileNotFoundError(f"no prompt {name!r} at {path}; known prompts: {known}") from None
