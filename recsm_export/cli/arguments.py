"""Command-line values shared by the tools."""

from __future__ import annotations


def comma_list(text: str | None) -> list[str]:
    """'openvino, cpu' -> ['openvino', 'cpu']; empty items dropped, None or '' -> []."""
    return [item.strip() for item in (text or "").split(",") if item.strip()]


def optional_value(argv: list[str], flag: str, default: str) -> list[str]:
    """`--foxglove` alone means `--foxglove DEFAULT`: the flag's value is optional where the next word is not a number
    (typer's options take a value always). '--flag=VALUE' and '--flag VALUE' pass as they are."""
    out = []
    for position, word in enumerate(argv):
        out.append(word)
        if word == flag:
            following = argv[position + 1] if position + 1 < len(argv) else None
            if following is None or not following.isdigit():
                out.append(default)
    return out
