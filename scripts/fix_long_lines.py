#!/usr/bin/env python3
"""Fix the long lines that `ruff format` cannot: comments, docstrings and string literals.

    .venv/bin/python scripts/fix_long_lines.py PATH...      (scripts/lint.sh --fix runs it)

After `ruff format`, what is still over the line length (E501) is text: comments, docstrings and
long string literals. This splits them, and nothing else:
- a comment line is wrapped (flowing into the comment line below when that continues it);
- a docstring line is wrapped (flowing into the next line of its paragraph; short tails are
  balanced); indented blocks inside docstrings (tables, usage lines) are left alone;
- a string literal is split into implicitly concatenated pieces at a space (never inside an
  f-string's braces), merged with the next piece when the group continues on the next line;
- a trailing comment that the formatter pushed onto a closing bracket (or into a parenthesised
  value) goes back above the line it belonged to.
Each file's AST, docstrings compared with whitespace collapsed, must come out equal to what came
in; a file where it does not is put back as it was and named. Left for a person: help texts and
other indented text blocks, and strings without a space to split at.
"""

from __future__ import annotations

import ast
import io
import os
import re
import subprocess
import sys
import textwrap
import tokenize

W = 99  # [tool.ruff] line-length
RUFF = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', '.venv', 'bin', 'ruff')
SKIP_DIRS = {'.venv', 'build', 'install', 'log', '__pycache__', '.git', '.hypothesis'}


def score(t, k):
    """Where to cut text t before index k: near the middle, better after ';', ':' or ','."""
    return abs(k - len(t) / 2) - (25 if t[k - 2] in ';:' else 12 if t[k - 2] == ',' else 0)


def long_lines(paths):
    out = subprocess.run(
        [RUFF, 'check', '--select', 'E501', '--output-format', 'concise', *paths],
        capture_output=True,
        text=True,
    ).stdout
    res = {}
    for ln in out.splitlines():
        m = re.match(r'(.+?):(\d+):\d+: E501', ln)
        if m:
            res.setdefault(os.path.abspath(m[1]), set()).add(int(m[2]))
    return res


def ruff_format(paths):
    subprocess.run([RUFF, 'format', '-q', *paths], check=False)


def parenthesised_comments(path):
    """`x = (\n    value  # comment\n)` (the formatter's answer to a long trailing comment)
    -> `# comment` above `x = value`."""
    L = open(path).read().split('\n')
    n = 0
    i = 0
    while i < len(L) - 2:
        a, b, c = L[i], L[i + 1], L[i + 2]
        m = re.match(r'^(\s*)(\S.*=) \($', a)
        comment = None
        if m and c.strip() == ')' and c[: len(m[1])] == m[1] and '#' in b:
            try:
                toks = list(tokenize.generate_tokens(io.StringIO(b.strip() + '\n').readline))
            except (tokenize.TokenError, SyntaxError):
                toks = []
            comment = next((t for t in toks if t.type == tokenize.COMMENT), None)
        if comment is not None:
            value = b.strip()[: comment.start[1]].rstrip()
            L[i : i + 3] = [m[1] + comment.string, f'{m[1]}{m[2]} {value}']
            n += 1
        i += 1
    if n:
        open(path, 'w').write('\n'.join(L))
    return n


def doc_ranges(src):
    rng = []
    for node in ast.walk(ast.parse(src)):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            b = node.body
            if (
                b
                and isinstance(b[0], ast.Expr)
                and isinstance(b[0].value, ast.Constant)
                and isinstance(b[0].value.value, str)
            ):
                rng.append((b[0].lineno, b[0].end_lineno, isinstance(node, ast.Module)))
    return rng


def wrap_text(text, width):
    """textwrap at width;
    a short last line (an orphan) is filled by narrowing the width a little."""
    lines = textwrap.wrap(text, width, break_long_words=False, break_on_hyphens=False)
    for w in range(width, max(20, width - 40), -1):
        alt = textwrap.wrap(text, w, break_long_words=False, break_on_hyphens=False)
        if len(alt) != len(lines):
            break
        if len(alt[-1]) >= 30:
            return alt
    return lines


def split_at(text, width):
    """(head, tail): head = longest word prefix of text fitting in width."""
    if len(text) <= width:
        return text, ''
    cut = text.rfind(' ', 0, width + 1)
    if cut <= 0:
        return text, ''
    return text[:cut].rstrip(), text[cut + 1 :].lstrip()


def split_bal(text, width, ind):
    """Like split_at, but when the tail would be a short orphan, split near the middle instead."""
    head, tail = split_at(text, width)
    if not tail or len(tail) >= 30:
        return head, tail
    body = text[len(ind) :]
    best = None
    for k in range(1, len(body)):
        if body[k - 1] == ' ' and body[k] != ' ' and len(ind) + k - 1 <= width:
            if best is None or score(body, k) < score(body, best):
                best = k
    if best is None:
        return head, tail
    return (ind + body[:best]).rstrip(), body[best:]


def fix_file(path, lines_no, keep_first_module_line):
    src = open(path).read()
    L = src.split('\n')
    rng = doc_ranges(src)
    changed = False
    for no in sorted(lines_no, reverse=True):
        i = no - 1
        line = L[i]
        if len(line) <= W:
            continue
        s = line.lstrip()
        ind = line[: len(line) - len(s)]
        if s.startswith('#') and not s.startswith('#!') and 'noqa' not in s:
            body = re.sub(r'^#+ ?', '', s)
            hashes = re.match(r'^#+ ?', s)[0]
            width = W - len(ind) - len(hashes)
            n = 1
            while True:
                new = wrap_text(body, width)
                nxt = L[i + n] if i + n < len(L) else ''
                ns = nxt.lstrip()
                if (
                    (n == 1 or len(new[-1]) < 30)
                    and nxt[: len(ind)] == ind
                    and ns.startswith(hashes)
                    and len(nxt) - len(ns) == len(ind)
                    and ns[len(hashes) :].strip()
                    and not re.match(r'[-*\d]|\s', ns[len(hashes) :])
                    and 'noqa' not in ns
                ):
                    # the comment line below continues this one: flow into it
                    body = body + ' ' + ns[len(hashes) :]
                    n += 1
                    continue
                break
            L[i : i + n] = [ind + hashes + t for t in wrap_text(body, width)]
            changed = True
            continue
        d = [r for r in rng if r[0] <= no <= r[1]]
        if not d:
            continue
        start, end, is_mod = d[0]
        if is_mod and no == start and keep_first_module_line:
            continue
        # docstring indent = indent of the opening line
        dl = L[start - 1]
        dind = dl[: len(dl) - len(dl.lstrip())]
        if no != start and ind != dind:
            continue  # an indented block inside the docstring: leave it
        if no == start and no == end:
            # one-line docstring: """text"""
            m = re.match(r'^(\s*)([rRuU]?""")(.*)(""")$', line)
            if not m:
                continue
            words = m[3]
            head, tail = split_bal(m[1] + m[2] + words + '"""', W, m[1])
            tail = tail[:-3] if tail.endswith('"""') else tail
            if not tail:
                head = head[:-3]
            out = [head]
            while tail:
                h, tail = split_at(dind + tail, W)
                out.append(h)
            # closing quotes
            if len(out[-1]) + 3 <= W:
                out[-1] += '"""'
            else:
                h, t = split_at(out[-1], W - 3)
                out[-1:] = [h, dind + t + '"""']
            L[i : i + 1] = out
            changed = True
            continue
        closing = line.endswith('"""') and no == end
        text = line[:-3] if closing else line
        head, tail = split_at(text, W - 3 if closing else W)
        if not tail:
            continue
        nxt = L[i + 1] if i + 1 < len(L) else ''
        # flow the overflow into the next line when it continues the same paragraph
        nxt_is_par = (
            not closing
            and no + 1 <= end
            and nxt.strip()
            and nxt[: len(dind)] == dind
            and not nxt[len(dind) :].startswith((' ', '-', '*', '"""', '>>>', '..', '|'))
            and not re.match(r'\d+[.)] ', nxt[len(dind) :])
            and not nxt.strip().startswith('"""')
        )
        if nxt_is_par:
            L[i : i + 2] = [head, dind + tail + ' ' + nxt[len(dind) :]]
            # reflow cascades
            j = i + 1
            while len(L[j]) > W:
                t = L[j][:-3] if L[j].endswith('"""') else L[j]
                h, tl = split_at(t, W - 3 if L[j].endswith('"""') else W)
                if not tl:
                    break
                if L[j].endswith('"""'):
                    L[j : j + 1] = [h, dind + tl + '"""']
                    break
                n2 = L[j + 1]
                if (
                    n2.strip()
                    and n2[: len(dind)] == dind
                    and not n2[len(dind) :].startswith((' ', '-', '*', '"""'))
                    and not n2.strip().startswith('"""')
                ):
                    L[j : j + 2] = [h, dind + tl + ' ' + n2[len(dind) :]]
                    j += 1
                else:
                    L[j : j + 1] = [h, dind + tl]
                    break
        else:
            head, tail = split_bal(text + ('"""' if closing else ''), W, ind)
            if closing and tail.endswith('"""'):
                tail = tail[:-3]
            if not tail:
                continue
            L[i : i + 1] = [head, dind + tail + ('"""' if closing else '')]
        changed = True
    if changed:
        open(path, 'w').write('\n'.join(L))


def brace_ok(body, k):
    depth = 0
    i = 0
    while i < k:
        c = body[i]
        if c in '{}' and i + 1 < len(body) and body[i + 1] == c and depth == 0:
            i += 2
            continue
        if c == '{':
            depth += 1
        elif c == '}':
            depth -= 1
        i += 1
    return depth == 0


def fix(path, nos):
    src = open(path).read()
    lines = src.split('\n')
    merged_into = set()
    edited = set()
    toks = list(tokenize.generate_tokens(io.StringIO(src).readline))
    depth = 0
    by_line = {}
    for t in toks:
        if t.type not in (tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT):
            by_line.setdefault(t.start[0], []).append(t)
    edits = []  # (line, startcol, endcol, replacement lines)
    first_on_line = {}
    for t in toks:
        if t.type == tokenize.OP and t.string in '([{':
            depth += 1
        elif t.type == tokenize.OP and t.string in ')]}':
            depth -= 1
        if t.type not in (
            tokenize.NL,
            tokenize.NEWLINE,
            tokenize.INDENT,
            tokenize.DEDENT,
            tokenize.COMMENT,
        ):
            first_on_line.setdefault(t.start[0], t)
        if t.type != tokenize.STRING or t.start[0] != t.end[0] or t.start[0] not in nos:
            continue
        sc, ec = t.start[1], t.end[1]
        if t.start[0] in merged_into or t.start[0] in edited:
            continue
        if not (
            sc < W < ec or (sc < W and len(lines[t.start[0] - 1].rstrip()) > W and ec >= W - 3)
        ):
            continue
        m = re.match(r'^([rRbBfFuU]{0,2})([\'"])(.*)\2$', t.string, re.S)
        if not m or t.string.startswith(("'''", '"""'), len(m[1])):
            continue
        pre, q, body = m[1], m[2], m[3]
        isf = 'f' in pre.lower()
        best = None
        cands = []
        for k in range(1, len(body)):
            if body[k - 1] == ' ' and body[k] != ' ' and sc + len(pre) + 1 + k + 1 <= W:
                if k >= 2 and body[k - 2] == '\\':
                    continue
                if isf and not brace_ok(body, k):
                    continue
                best = k
                cands.append(k)
        if best is None or best < 10:
            continue
        first = first_on_line[t.start[0]] is t
        nl0 = by_line.get(t.start[0] + 1, [])
        may_merge = (
            (first or depth > 0)
            and not lines[t.start[0] - 1][ec:].strip()
            and nl0
            and nl0[0].type == tokenize.STRING
        )
        if not may_merge and len(body) - best < 30:
            best = min(
                cands,
                key=lambda k: (
                    abs(k - len(body) / 2)
                    - (25 if body[k - 2] in ';:' else 12 if body[k - 2] == ',' else 0)
                ),
            )
        p1, p2 = body[:best], body[best:]

        def piece(b):
            pp = pre
            if isf and '{' not in b and '}' not in b:
                pp = pre.replace('f', '').replace('F', '')
            return pp + q + b + q

        line = lines[t.start[0] - 1]
        ind = re.match(r'\s*', line)[0]
        first = first_on_line[t.start[0]] is t
        merged = None
        nl = by_line.get(t.start[0] + 1, [])
        if (
            (first or depth > 0)
            and not lines[t.start[0] - 1][ec:].strip()
            and nl
            and nl[0].type == tokenize.STRING
            and t.start[0] not in merged_into
        ):
            rest = [x for x in nl[1:] if not (x.type == tokenize.OP and x.string in ',)')]
            m2 = re.match(r'^([rRbBfFuU]{0,2})([\'"])(.*)\2$', nl[0].string, re.S)
            if (
                not rest
                and m2
                and m2[2] == q
                and not nl[0].string.startswith(("'''", '"""'), len(m2[1]))
                and ('r' in m2[1].lower()) == ('r' in pre.lower())
                and 'b' not in (m2[1] + pre).lower()
            ):
                f2 = 'f' in m2[1].lower()
                b2 = m2[3]
                nb = p2 + b2
                if f2 or (isf and ('{' in p2 or '}' in p2)):
                    # one f-string: escape braces of the plain part
                    pa = (
                        p2
                        if (isf or not ('{' in p2 or '}' in p2))
                        else p2.replace('{', '{{').replace('}', '}}')
                    )
                    pb = b2 if f2 else b2.replace('{', '{{').replace('}', '}}')
                    nb = pa + pb
                    np = 'f' + pre.replace('f', '').replace('F', '')
                else:
                    np = pre.replace('f', '').replace('F', '')
                merged = (np + q + nb + q, nl[0].start[1], nl[0].end[1])
                merged_into.add(t.start[0] + 1)
        edits.append((t.start[0], sc, ec, piece(p1), piece(p2), depth, first, ind, merged))
        edited.add(t.start[0])
    for ln, sc, ec, a, b, d, first, ind, merged in sorted(edits, reverse=True):
        line = lines[ln - 1]
        if merged:
            nxt = lines[ln]
            lines[ln - 1 : ln + 1] = [
                line[:sc] + a + line[ec:].rstrip() if False else line[:sc] + a,
                nxt[: merged[1]] + merged[0] + nxt[merged[2] :],
            ]
            continue
        if first:
            new = [line[:sc] + a, ind + b + line[ec:]]
        elif d > 0:
            new = [line[:sc] + a, ind + '    ' + b + line[ec:]]
        else:
            new = [line[:sc] + '(', ind + '    ' + a, ind + '    ' + b, ind + ')' + line[ec:]]
        lines[ln - 1 : ln] = new
    if edits:
        open(path, 'w').write('\n'.join(lines))
    return len(edits)


def move_comments(path):
    src = open(path).read()
    lines = src.split('\n')
    toks = list(tokenize.generate_tokens(io.StringIO(src).readline))
    stack, match = [], {}
    for t in toks:
        if t.type == tokenize.OP and t.string in '([{':
            stack.append(t)
        elif t.type == tokenize.OP and t.string in ')]}':
            o = stack.pop()
            match[(t.start[0], t.start[1])] = o.start[0]
    moves = []
    for i, line in enumerate(lines):
        m = re.match(r'^(\s*)([)\]}][)\]},]*:?)\s+(#.*)$', line)
        if not m:
            continue
        open_line = match.get((i + 1, len(m[1])))
        if open_line is None:
            continue
        moves.append((i, open_line - 1, m[3]))
    for i, o, comment in sorted(moves, reverse=True):
        lines[i] = lines[i][: lines[i].index(comment)].rstrip()
        ind = re.match(r'\s*', lines[o])[0]
        lines.insert(o, ind + comment)
    if moves:
        open(path, 'w').write('\n'.join(lines))
        return len(moves)
    return 0


def bal_split(ind, text, width):
    best = None
    for k in range(1, len(text)):
        if text[k - 1] == ' ' and text[k] != ' ' and len(ind) + k - 1 <= width:
            if best is None or score(text, k) < score(text, best):
                best = k
    return best


def rebalance(path):
    src = open(path).read()
    L = src.split('\n')
    tree = ast.parse(src)
    docs = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            b = node.body
            if (
                b
                and isinstance(b[0], ast.Expr)
                and isinstance(b[0].value, ast.Constant)
                and isinstance(b[0].value.value, str)
            ):
                docs.append((b[0].lineno, b[0].end_lineno))
    changed = 0
    for start, end in sorted(docs, reverse=True):
        if end == start:
            continue
        last = L[end - 1]
        prev = L[end - 2]
        ls, ps = last.lstrip(), prev.lstrip()
        li, pi = last[: len(last) - len(ls)], prev[: len(prev) - len(ps)]
        if not ls.endswith('"""') or ls == '"""' or len(ls) >= 30 or len(ls.split()) > 3:
            continue
        if end - 1 == start:  # prev is the opening line
            m = re.match(r'^(\s*[rRuU]?""")(.*)$', prev)
            if not m or not m[2].strip():
                continue
            pi, ps = m[1], m[2]
        elif li != pi or not ps or ps.startswith(('-', '*', '"""')):
            continue
        if len(prev) < W - 10:
            continue  # not a split of ours: the previous line was not full
        text = ps + ' ' + ls
        k = bal_split(pi, text, W)
        if k is None:
            continue
        L[end - 2 : end] = [(pi + text[:k]).rstrip(), li + text[k:]]
        changed += 1
    if changed:
        open(path, 'w').write('\n'.join(L))
    return changed


def docstring_norm(src):
    tree = ast.parse(src)
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            b = node.body
            if (
                b
                and isinstance(b[0], ast.Expr)
                and isinstance(b[0].value, ast.Constant)
                and isinstance(b[0].value.value, str)
            ):
                b[0].value.value = ' '.join(b[0].value.value.split())
    return ast.dump(tree)


def python_files(paths):
    for p in paths:
        if os.path.isdir(p):
            for root, dirs, files in os.walk(p):
                dirs[:] = sorted(d for d in dirs if d not in SKIP_DIRS)
                yield from (os.path.join(root, f) for f in sorted(files) if f.endswith('.py'))
        elif p.endswith('.py'):
            yield p


def main(argv):
    if not argv or argv[0].startswith('-'):
        print(__doc__.split('\n\n')[1], file=sys.stderr)
        return 2
    files = [os.path.abspath(f) for f in python_files(argv)]
    before = {f: open(f).read() for f in files}
    ruff_format(files)
    for f in files:
        if move_comments(f) + parenthesised_comments(f):
            pass
    ruff_format(files)
    for f, nos in long_lines(files).items():
        t = open(f).read()
        fix_file(f, nos, '__doc__.splitlines()[0]' in t)
    for _ in range(8):
        n = sum(fix(f, nos) for f, nos in long_lines(files).items())
        ruff_format(files)
        if not n:
            break
    for f in files:
        rebalance(f)
    ruff_format(files)
    bad = 0
    for f in files:
        now = open(f).read()
        if now != before[f] and docstring_norm(now) != docstring_norm(before[f]):
            open(f, 'w').write(before[f])
            print(
                f'fix_long_lines: {os.path.relpath(f)}: the code would change; left as it was',
                file=sys.stderr,
            )
            bad += 1
    return 1 if bad else 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
