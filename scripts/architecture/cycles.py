#!/usr/bin/env python3
"""File-level import cycles in each crate: an edge a -> b when a.rs names a path into b.rs
(`use crate::…`, `use super::…`, `crate::x::y` in code). A parent's `pub use` of its own
children (a facade) and `mod` declarations are not edges."""
import os, re, sys

def crate_roots(ws):
    out = []
    for root, dirs, files in os.walk(ws):
        dirs[:] = [d for d in dirs if d not in ('target', '.git', 'node_modules')]
        if 'Cargo.toml' in files and os.path.isdir(os.path.join(root, 'src')):
            out.append(root)
    return out

def modules(src):
    mods = {}
    for root, _, files in os.walk(src):
        for f in files:
            if not f.endswith('.rs'): continue
            p = os.path.join(root, f)
            rel = os.path.relpath(p, src)[:-3].split(os.sep)
            if rel[-1] in ('lib', 'main', 'mod'): rel = rel[:-1]
            if rel and rel[0] == 'bin': continue
            mods[tuple(rel)] = p
    return mods

PATH = re.compile(r'\b(crate|super|self)((?:::\w+)+)')
def strip(line):
    line = re.sub(r'"(\\.|[^"\\])*"', '""', line)
    return re.sub(r'//.*', '', line)

def edges(mods):
    g = {m: set() for m in mods}
    for m, p in mods.items():
        is_dir = os.path.basename(p) in ('mod.rs', 'lib.rs', 'main.rs')
        text = '\n'.join(strip(l) for l in open(p).read().split('\n'))
        # drop #[cfg(test)] mod tests { ... } at the end: tests are not the module's design
        cut = re.search(r'\n#\[cfg\(test\)\]\s*\nmod tests', text)
        if cut: text = text[:cut.start()]
        # join `use` groups: crate::a::{b, c::d}
        for stmt in re.finditer(r'(?m)^\s*(pub(?:\([^)]*\))?\s+)?use\s+([^;]+);', text):
            facade = stmt.group(1) is not None
            body = stmt.group(2)
            for target in expand(body):
                add(g, mods, m, is_dir, target, facade)
        for line in text.split('\n'):
            if re.match(r'\s*(pub(\([^)]*\))?\s+)?use\s', line): continue
            for mm in PATH.finditer(strip(line)):
                add(g, mods, m, is_dir, [mm.group(1)] + mm.group(2).split('::')[1:], False)
    return g

def expand(body):
    body = re.sub(r'\s+', '', body)
    def rec(prefix, s):
        if '{' not in s:
            return [prefix + [x for x in s.split('::') if x]]
        i = s.index('{'); head = s[:i]; inner = s[i+1:s.rindex('}')] if '}' in s else s[i+1:]
        parts, depth, cur = [], 0, ''
        for ch in inner:
            if ch == ',' and depth == 0: parts.append(cur); cur = ''; continue
            depth += ch == '{'; depth -= ch == '}'; cur += ch
        if cur: parts.append(cur)
        out = []
        base = prefix + [x for x in head.split('::') if x]
        for part in parts: out += rec(base, part)
        return out
    return rec([], body)

def add(g, mods, m, is_dir, path, facade):
    if not path or path[0] not in ('crate', 'super', 'self'): return
    here = list(m) if is_dir else list(m[:-1])  # the module `self` refers to, for a file
    selfmod = list(m)
    if path[0] == 'crate': base = []; rest = path[1:]
    elif path[0] == 'self': base = selfmod; rest = path[1:]
    else:
        base = selfmod[:-1]; rest = path[1:]
        while rest and rest[0] == 'super': base = base[:-1]; rest = rest[1:]
    full = base + [x for x in rest if x not in ('self', '*')]
    # longest prefix that is a module file
    for k in range(len(full), -1, -1):
        t = tuple(full[:k])
        if t in mods:
            if t == m: return
            if facade and t[:len(m)] == m: return  # parent re-exporting its own child
            if t == tuple(m[:len(t)]) and len(t) < len(m) and k == len(full) : return
            g[m].add(t); return

def cycles(g):
    idx, low, st, on, out, n = {}, {}, [], set(), [], [0]
    sys.setrecursionlimit(10000)
    def sc(v):
        idx[v] = low[v] = n[0]; n[0] += 1; st.append(v); on.add(v)
        for w in g[v]:
            if w not in idx: sc(w); low[v] = min(low[v], low[w])
            elif w in on: low[v] = min(low[v], idx[w])
        if low[v] == idx[v]:
            comp = []
            while True:
                w = st.pop(); on.discard(w); comp.append(w)
                if w == v: break
            if len(comp) > 1: out.append(comp)
    for v in g:
        if v not in idx: sc(v)
    return out

bad = 0
for root in sorted(crate_roots(sys.argv[1] if len(sys.argv) > 1 else '.')):
    mods = modules(os.path.join(root, 'src'))
    for comp in cycles(edges(mods)):
        bad += 1
        names = sorted('::'.join(c) or '(root)' for c in comp)
        print(f'{root}: import circle: ' + ' <-> '.join(names))
        g = edges(mods)
        for a in comp:
            print('    ', '::'.join(a) or '(root)', '->', sorted('::'.join(b) or '(root)' for b in g[a] if b in comp))
sys.exit(1 if bad else 0)
