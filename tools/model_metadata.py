#!/usr/bin/env python3
"""Shows or sets the metadata of a grevit model file (safetensors), leaving its tensors untouched.

    tools/model_metadata.py FILE                      print the metadata, one key=value per line
    tools/model_metadata.py FILE --set KEY=VALUE ...  write the keys into FILE (in place, atomically)

The header is the safetensors JSON (8-byte little-endian length, then JSON padded with spaces to a
multiple of 8 bytes); only its "__metadata__" object changes, and the tensor bytes are copied as
they are. The C++ loader checks every key it reads when the model is loaded.
"""
import argparse
import json
import os
import struct
import sys


def read(path):
    with open(path, "rb") as f:
        raw = f.read()
    if len(raw) < 8:
        sys.exit(f"{path}: not a safetensors file (shorter than its 8-byte header length)")
    (n,) = struct.unpack("<Q", raw[:8])
    if 8 + n > len(raw):
        sys.exit(f"{path}: header length {n} runs past the end of the file ({len(raw)} bytes)")
    try:
        header = json.loads(raw[8:8 + n].decode("utf-8"))
    except ValueError as e:
        sys.exit(f"{path}: the header is not JSON ({e})")
    if not isinstance(header, dict):
        sys.exit(f"{path}: the header is not a JSON object")
    return header, raw[8 + n:]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("file")
    ap.add_argument("--set", nargs="+", metavar="KEY=VALUE", default=[])
    a = ap.parse_args()
    header, data = read(a.file)
    meta = header.get("__metadata__", {})
    if not a.set:
        for k in sorted(meta):
            print(f"{k}={meta[k]}")
        return
    for kv in a.set:
        if "=" not in kv or kv.startswith("="):
            sys.exit(f"--set: expected KEY=VALUE, got '{kv}'")
        k, v = kv.split("=", 1)
        meta[k] = v
    header["__metadata__"] = meta
    text = json.dumps(header, separators=(",", ":"))
    text += " " * (-len(text) % 8)
    tmp = a.file + ".tmp"
    with open(tmp, "wb") as f:
        f.write(struct.pack("<Q", len(text)))
        f.write(text.encode("utf-8"))
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, a.file)


if __name__ == "__main__":
    main()
