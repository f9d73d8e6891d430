"""asammdf's value-to-text conversion, for the coded channels of every MDF4 file the runtime
writes (trace.mf4's mode and scheme, `cal measure`'s enumerations), so tools show the names."""

from __future__ import annotations


def value_to_text(texts: dict[int, str]) -> dict[str, object]:
    """asammdf's value-to-text conversion of `texts`, as the dict its Signal takes."""
    conversion: dict[str, object] = {}
    for i, (value, text) in enumerate(texts.items()):
        conversion[f"val_{i}"] = value
        conversion[f"text_{i}"] = text.encode()
    return conversion
