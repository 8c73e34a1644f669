"""Command-line values shared by the tools."""

from __future__ import annotations


def comma_list(text: str | None) -> list[str]:
    """'openvino, cpu' -> ['openvino', 'cpu']; empty items dropped, None or '' -> []."""
    return [item.strip() for item in (text or "").split(",") if item.strip()]
