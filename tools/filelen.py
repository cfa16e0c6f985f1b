#!/usr/bin/env python3
"""Non-test lines of the .rs files under a dir: every line of a file outside its
`#[cfg(test)] mod x { ... }` blocks; files under a tests/ folder or named tests.rs are test
code and left out. Prints the files with at least MIN such lines (1000 unless told), longest
first, and their count. Usage: filelen.py DIR [MIN]"""
import os, sys
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from fnlen import code_only, is_test_file, test_spans

root, least = sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 1000
res = []
for d, _, fs in os.walk(root):
    if os.sep + 'target' in d: continue
    for f in fs:
        if not f.endswith('.rs'): continue
        p = os.path.join(d, f)
        rel = os.path.relpath(p, root)
        if is_test_file(rel): continue
        code = code_only(open(p, errors='replace').read())
        lines = code.count('\n')
        for a, b in test_spans(code):
            lines -= code.count('\n', a, b + 1) + 1
        if lines >= least: res.append((lines, rel))
res.sort(reverse=True)
for n, p in res:
    print(f"{n:5d} {p}")
print(f"{len(res)} files with >= {least} non-test lines")
