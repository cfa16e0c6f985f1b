#!/usr/bin/env python3
"""Longest functions (lines from `fn` to its closing brace) in the .rs files under a dir,
with a small Rust lexer (comments, strings, raw strings, chars vs lifetimes) so that braces
in literals do not count. Usage: fnlen.py DIR [TOP]"""
import os, re, sys

def code_only(src):
    """src with comments and literal contents blanked (newlines kept)."""
    out, i, n = [], 0, len(src)
    while i < n:
        c = src[i]
        if src.startswith('//', i):
            j = src.find('\n', i); j = n if j < 0 else j
            out.append(' ' * (j - i)); i = j
        elif src.startswith('/*', i):
            depth, j = 1, i + 2
            while j < n and depth:
                if src.startswith('/*', j): depth += 1; j += 2
                elif src.startswith('*/', j): depth -= 1; j += 2
                else: j += 1
            out.append(re.sub(r'[^\n]', ' ', src[i:j])); i = j
        elif re.match(r'b?r#*"', src[i:i+40]) and (i == 0 or not (src[i-1].isalnum() or src[i-1] == '_')):
            m = re.match(r'b?r(#*)"', src[i:]); hashes = m.group(1)
            end = src.find('"' + hashes, i + m.end()); end = n if end < 0 else end + 1 + len(hashes)
            out.append(re.sub(r'[^\n]', ' ', src[i:end])); i = end
        elif c == '"':
            j = i + 1
            while j < n and src[j] != '"':
                j += 2 if src[j] == '\\' else 1
            out.append(re.sub(r'[^\n]', ' ', src[i:j+1])); i = j + 1
        elif c == "'":
            m = re.match(r"'(\\(x[0-9a-fA-F]{2}|u\{[0-9a-fA-F]+\}|.)|[^\\'])'", src[i:])
            if m: out.append(' ' * m.end()); i += m.end()
            else: out.append(c); i += 1
        else:
            out.append(c); i += 1
    return ''.join(out)

fn_re = re.compile(r'\bfn\s+(\w+)')
root, top = sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 5
res = []
for d, _, fs in os.walk(root):
    for f in fs:
        if not f.endswith('.rs'): continue
        p = os.path.join(d, f)
        code = code_only(open(p, errors='replace').read())
        for m in fn_re.finditer(code):
            j = m.end(); depth = 0
            # the body starts at the first '{' before any ';' (a declaration has none)
            while j < len(code) and code[j] not in '{;': j += 1
            if j >= len(code) or code[j] == ';': continue
            start_line = code.count('\n', 0, m.start()) + 1
            while j < len(code):
                if code[j] == '{': depth += 1
                elif code[j] == '}':
                    depth -= 1
                    if depth == 0: break
                j += 1
            end_line = code.count('\n', 0, j) + 1
            res.append((end_line - start_line + 1, os.path.relpath(p, root), start_line, m.group(1)))
res.sort(reverse=True)
for n, p, l, name in res[:top]:
    print(f"{n:5d} {p}:{l} {name}")
