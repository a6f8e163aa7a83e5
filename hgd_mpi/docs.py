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


def update_readme(path):
    """Replace the table between the keys markers of README.md."""
    from pathlib import Path
    p = Path(path)
    text = p.read_text()
    head, rest = text.split("<!-- keys:begin -->")
    _, tail = rest.split("<!-- keys:end -->")
    p.write_text(f"{head}<!-- keys:begin -->\n{keys_markdown()}\n<!-- keys:end -->{tail}")


if __name__ == "__main__":
    import sys
    update_readme(sys.argv[1] if len(sys.argv) > 1 else "README.md")
