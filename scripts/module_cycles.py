#!/usr/bin/env python3
"""Pairs of modules in one crate that use each other (code, not doc links):
prints each pair and exits 1 if there is any."""
import glob
import os
import re
import sys

bad = 0
for crate in sorted(glob.glob("crates/*/src")) + ["python/src"]:
    mods = {}
    for f in glob.glob(crate + "/**/*.rs", recursive=True):
        name = os.path.splitext(os.path.relpath(f, crate))[0].replace("/", "::")
        if name in ("lib", "main"):
            continue
        code = "\n".join(l for l in open(f) if not l.lstrip().startswith("//"))
        mods[name] = set(re.findall(r"\bcrate::([a-z_0-9]+)", code)) | set(re.findall(r"\bsuper::([a-z_0-9]+)", code))
    for a, used in sorted(mods.items()):
        for b in sorted(used):
            if b in mods and a in mods[b] and a < b:
                print(f"{crate}: {a} <-> {b}")
                bad += 1
sys.exit(1 if bad else 0)
