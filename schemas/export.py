"""Write the JSON Schema of every wire message into ``schemas/jsonschema/<Message>.json``.

Run ``python -m wastedepth.schemas.export`` after changing a model; ``--check`` exits 1 (and
names the files) when the committed schemas differ from the models, which the tests also check.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from wastedepth.schemas.messages import MESSAGES, SCHEMA_VERSION

OUT = Path(__file__).resolve().parent / "jsonschema"


def schema_texts() -> dict[str, str]:
    """File name -> JSON Schema text (2-space indented, trailing newline) of each message."""
    texts = {}
    for model in MESSAGES:
        schema = model.model_json_schema(mode="validation")
        schema["title"] = model.wire_type()  # DetectionsMsg is "Detections" on the wire
        schema["$id"] = f"wastedepth/{model.wire_type()}/v{SCHEMA_VERSION}"
        schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
        texts[f"{model.wire_type()}.json"] = json.dumps(schema, indent=2, sort_keys=True) + "\n"
    return texts


def main(out: Path = OUT, check: bool = False) -> int:
    stale = []
    out.mkdir(parents=True, exist_ok=True)
    for name, text in schema_texts().items():
        path = out / name
        if path.exists() and path.read_text() == text:
            continue
        stale.append(name)
        if not check:
            path.write_text(text)
    if check and stale:
        print(f"out of date in {out}: {', '.join(stale)} (run python -m wastedepth.schemas.export)")
        return 1
    print(f"{'checked' if check else 'wrote'} {len(MESSAGES)} schemas in {out}")
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=OUT)
    p.add_argument("--check", action="store_true", help="only compare, exit 1 when out of date")
    a = p.parse_args()
    sys.exit(main(a.out, a.check))
