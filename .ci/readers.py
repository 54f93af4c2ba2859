"""Opens every artifact of a make-paper store in the readers people use (pyarrow, pandas, mcap,
safetensors) and checks each against `schemas/`: the Arrow schema of each Parquet table (names,
types, nullability, metadata keys), the JSON Schema of each MCAP channel (embedded schema equal
to the file, every message valid JSON carrying the required fields), and the decoder weights
(float32, finite). Exit 1 naming each mismatch.

    python .ci/readers.py STORE SCHEMAS_DIR

A CI check only: these packages are never dependencies of make-paper.
"""

import json
import pathlib
import sys

import mcap.reader
import numpy as np
import pandas
import pyarrow as pa
import pyarrow.parquet as pq
import safetensors.numpy

# (stage, file name) -> the schema file that documents it.
TABLES = {
    ("preprocess", "epochs.parquet"): "epochs.arrow.json",
    ("decoder", "bank.parquet"): "feedback_bank.arrow.json",
    ("decoder", "curve.parquet"): "decoder_curve.arrow.json",
    ("metrics", "curve.parquet"): "metrics_curve.arrow.json",
    ("metrics", "episodes.parquet"): "metrics_episodes.arrow.json",
    ("metrics", "final.parquet"): "metrics_final.arrow.json",
    ("metrics", "train.parquet"): "metrics_train.arrow.json",
}

SIMPLE_TYPES = {
    "Utf8": pa.string(),
    "Float32": pa.float32(),
    "Float64": pa.float64(),
    "UInt8": pa.uint8(),
    "UInt32": pa.uint32(),
    "UInt64": pa.uint64(),
    "Int64": pa.int64(),
    "Boolean": pa.bool_(),
}


def expected_type(field, metadata):
    name = field["type"]
    if name in SIMPLE_TYPES:
        return SIMPLE_TYPES[name]
    if name.startswith("FixedSizeList<") and name.endswith(">"):
        size = 1
        for key in field["list_size"]:
            size *= int(metadata[key])
        item = pa.field("item", SIMPLE_TYPES[name[len("FixedSizeList<"):-1]], nullable=False)
        return pa.list_(item, size)
    raise ValueError(f"unknown type {name} in the schema of {field['name']}")


def check_table(path, schema_file, problems):
    documented = json.loads(schema_file.read_text())
    table = pq.read_table(path)
    # The documented keys, where Arrow readers look: in the schema (`table.schema.metadata`).
    metadata = {k.decode(): v.decode() for k, v in (table.schema.metadata or {}).items()}
    names = [f["name"] for f in documented["fields"]]
    if table.schema.names != names:
        problems.append(f"{path}: columns {table.schema.names}, {schema_file.name} says {names}")
        return
    for field in documented["fields"]:
        actual = table.schema.field(field["name"])
        want = expected_type(field, metadata)
        if not actual.type.equals(want, check_metadata=False) or actual.nullable != field["nullable"]:
            problems.append(
                f"{path}: {field['name']} is {actual.type} (nullable {actual.nullable}), "
                f"{schema_file.name} says {want} (nullable {field['nullable']})"
            )
    for key in documented.get("metadata", {}):
        if key not in metadata:
            problems.append(f"{path}: metadata key {key} missing ({schema_file.name} documents it)")
    frame = pandas.read_parquet(path)
    if len(frame) != table.num_rows:
        problems.append(f"{path}: pandas reads {len(frame)} rows, pyarrow {table.num_rows}")


def check_mcap(path, schemas_dir, problems):
    counts = {}
    with open(path, "rb") as f:
        reader = mcap.reader.make_reader(f)
        for schema, channel, message in reader.iter_messages():
            documented = schemas_dir / "mcap" / f"{schema.name}.json"
            if schema.name not in counts:
                counts[schema.name] = 0
                if not documented.is_file():
                    problems.append(f"{path}: channel {channel.topic} has schema {schema.name}, not in schemas/mcap/")
                elif json.loads(schema.data) != json.loads(documented.read_text()):
                    problems.append(f"{path}: the embedded schema {schema.name} differs from {documented}")
            counts[schema.name] += 1
            if channel.message_encoding != "json" or not documented.is_file():
                continue
            body = json.loads(message.data)
            required = json.loads(documented.read_text()).get("required", [])
            missing = [r for r in required if r not in body]
            if missing:
                problems.append(f"{path}: a {schema.name} message lacks {missing}")
    if not counts:
        problems.append(f"{path}: no messages")
    return counts


def check_weights(path, problems):
    tensors = safetensors.numpy.load_file(str(path))
    if not tensors:
        problems.append(f"{path}: no tensors")
    for name, tensor in tensors.items():
        # BatchNorm's step counter is an integer, as in PyTorch's state dicts.
        want = np.int64 if name.endswith(".num_batches_tracked") else np.float32
        if tensor.dtype != want or not np.isfinite(tensor).all():
            problems.append(f"{path}: tensor {name} is {tensor.dtype} (expected {np.dtype(want)}), all finite: {np.isfinite(tensor).all()}")


def main():
    store, schemas_dir = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])
    problems, opened = [], {}
    for instance in sorted((store / "objects").iterdir()):
        stage = json.loads((instance / "manifest.json").read_text())["stage"]
        for path in sorted((instance / "out").rglob("*")):
            kind = None
            if path.suffix == ".parquet":
                schema = TABLES.get((stage, path.name))
                if schema is None:
                    problems.append(f"{path}: a {stage} table that no schema in {schemas_dir} documents")
                    continue
                check_table(path, schemas_dir / schema, problems)
                kind = schema
            elif path.suffix == ".mcap":
                check_mcap(path, schemas_dir, problems)
                kind = "mcap"
            elif path.suffix == ".safetensors":
                check_weights(path, problems)
                kind = "safetensors"
            if kind:
                opened[kind] = opened.get(kind, 0) + 1
    for kind in list(TABLES.values()) + ["mcap", "safetensors"]:
        if kind not in opened:
            problems.append(f"the store holds no {kind} file to check")
    print("opened: " + ", ".join(f"{n} {kind}" for kind, n in sorted(opened.items())))
    for p in problems:
        print("MISMATCH " + p)
    sys.exit(1 if problems else 0)


if __name__ == "__main__":
    main()
