#!/usr/bin/env python3
"""Fetches the vendored holosoma policies from PyPI and verifies them against the manifest.

usage: fetch.py [--check]

Downloads `holosoma-inference` at the manifest's version with `pip download --no-deps`,
checks the wheel's sha256, takes each listed file out of it, checks its size and sha256 and
writes it beside the manifest (atomically). With --check it only verifies the files already
there and downloads nothing. Exits 1, naming the file and the expected hash, on a mismatch.
Python standard library and pip only.
"""
import hashlib
import os
import subprocess
import sys
import tempfile
import tomllib
import zipfile
from pathlib import Path

HERE = Path(__file__).resolve().parent / "holosoma"


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def main() -> int:
    manifest = tomllib.loads((HERE / "manifest.toml").read_text())
    bad = 0
    if "--check" in sys.argv[1:]:
        for f in manifest["file"]:
            path = HERE / f["file"]
            if not path.exists():
                print(f"{path}: missing (expected sha256 {f['sha256']})")
                bad += 1
                continue
            got = sha256(path.read_bytes())
            if got != f["sha256"]:
                print(f"{path}: sha256 {got}, expected {f['sha256']}")
                bad += 1
            else:
                print(f"{path}: ok")
        return 1 if bad else 0
    with tempfile.TemporaryDirectory() as tmp:
        spec = f"{manifest['package']}=={manifest['version']}"
        subprocess.run(
            [sys.executable, "-m", "pip", "download", "--no-deps", "-q", "-d", tmp, spec],
            check=True,
        )
        wheel = Path(tmp) / manifest["wheel"]
        got = sha256(wheel.read_bytes())
        if got != manifest["wheel_sha256"]:
            print(f"{wheel.name}: sha256 {got}, expected {manifest['wheel_sha256']}")
            return 1
        with zipfile.ZipFile(wheel) as z:
            for f in manifest["file"]:
                data = z.read(f["wheel_path"])
                got = sha256(data)
                if got != f["sha256"] or len(data) != f["bytes"]:
                    print(f"{f['wheel_path']}: sha256 {got} ({len(data)} bytes), expected {f['sha256']} ({f['bytes']})")
                    bad += 1
                    continue
                out = HERE / f["file"]
                part = out.with_suffix(".part")
                part.write_bytes(data)
                os.replace(part, out)
                print(f"{out}: ok ({f['sha256']})")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
