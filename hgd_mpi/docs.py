"""The scene-key table of README.md, generated from the schema."""
from .config import SCHEMA


def keys_markdown():
    lines = ["| key | unit | default | valid range | meaning |", "| --- | --- | --- | --- | --- |"]
    for section, keys in SCHEMA.items():
        for name, spec in keys.items():
            default = "required" if spec.required else (spec.default_text if spec.default is None else
                                                          repr(spec.default).replace("'", '"'))
            if isinstance(spec.default, bool):
                default = str(spec.default).lower()
            unit = spec.unit or "-"
            rng = "table array" if spec.kind == "layers" else spec.range_text()
            lines.append(f"| `[{section}] {name}` | {unit} | {default} | {rng} | {spec.doc} |")
    return "\n".join(lines)
