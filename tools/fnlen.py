#!/usr/bin/env python3
"""Longest functions (lines from `fn` to its closing brace) in the .rs files under a dir,
with a small Rust lexer (comments, strings, raw strings, chars vs lifetimes) so that braces
in literals do not count. Usage: fnlen.py [--no-tests] DIR [TOP]

--no-tests leaves out test code: files under a tests/ folder or named tests.rs, and
functions inside a `#[cfg(test)]` module or marked `#[test]`."""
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
test_mod_re = re.compile(r'#\[cfg\(test\)\]\s*(?:pub(?:\([\w:]+\))?\s+)?mod\s+\w+\s*\{')


def is_test_file(path):
    """A file that only a test build compiles: an integration test or a `tests.rs` module."""
    parts = path.split(os.sep)
    return 'tests' in parts[:-1] or parts[-1] == 'tests.rs'


def block_end(code, j):
    """Index of the '}' closing the '{' at code[j]."""
    depth = 0
    while j < len(code):
        if code[j] == '{': depth += 1
        elif code[j] == '}':
            depth -= 1
            if depth == 0: return j
        j += 1
    return len(code)


def test_spans(code):
    """(start, end) offsets of the `#[cfg(test)] mod x { ... }` blocks of `code`."""
    return [(m.start(), block_end(code, m.end() - 1)) for m in test_mod_re.finditer(code)]


def functions(code):
    """(lines, first line, name, start offset, preceding text) of each fn with a body."""
    out = []
    for m in fn_re.finditer(code):
        j = m.end()
        # the body starts at the first '{' before any ';' (a declaration has none)
        while j < len(code) and code[j] not in '{;': j += 1
        if j >= len(code) or code[j] == ';': continue
        start_line = code.count('\n', 0, m.start()) + 1
        end_line = code.count('\n', 0, block_end(code, j)) + 1
        out.append((end_line - start_line + 1, start_line, m.group(1), m.start()))
    return out


def main(argv):
    no_tests = '--no-tests' in argv
    args = [a for a in argv if a != '--no-tests']
    root, top = args[0], int(args[1]) if len(args) > 1 else 5
    res = []
    for d, _, fs in os.walk(root):
        if os.sep + 'target' in d: continue
        for f in fs:
            if not f.endswith('.rs'): continue
            p = os.path.join(d, f)
            rel = os.path.relpath(p, root)
            if no_tests and is_test_file(rel): continue
            code = code_only(open(p, errors='replace').read())
            spans = test_spans(code) if no_tests else []
            for n, line, name, at in functions(code):
                if any(a <= at <= b for a, b in spans): continue
                if no_tests and re.search(r'#\[test\]\s*(#\[[^\]]*\]\s*)*(pub\s+)?$', code[max(0, at - 200):at]):
                    continue
                res.append((n, rel, line, name))
    res.sort(reverse=True)
    for n, p, l, name in res[:top]:
        print(f"{n:5d} {p}:{l} {name}")


if __name__ == '__main__':
    main(sys.argv[1:])
