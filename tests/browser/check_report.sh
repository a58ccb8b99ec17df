#!/usr/bin/env bash
# Open a report page in headless Debian chromium and check that it rendered:
# the screenshot is not blank, and no <img> failed to load (each img has an onerror that marks
# it data-broken in the DOM). Usage: check_report.sh PAGE.html [SCREENSHOT.png]
# Prints "OK ..." and exits 0 when the page rendered; exits 1 with the reason otherwise.
set -euo pipefail

page=$(realpath "$1")
shot=${2:-}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
[ -n "$shot" ] || shot="$work/shot.png"

browser=$(command -v chromium || command -v chromium-browser || true)
if [ -z "$browser" ]; then
    echo "chromium is not installed (apt-get install -y chromium)" >&2
    exit 1
fi

flags=(--headless --no-sandbox --disable-gpu --disable-quic --no-first-run
       --disable-background-networking --disable-component-update --disable-sync
       --hide-scrollbars --window-size=1280,2000)

timeout 120 "$browser" "${flags[@]}" --user-data-dir="$work/p1" \
    --screenshot="$shot" "file://$page" >"$work/shot.log" 2>&1 || {
    echo "chromium failed to take a screenshot of $page:" >&2
    tail -20 "$work/shot.log" >&2
    exit 1
}
# The DOM after the images had time to load (virtual time runs until loading is done).
timeout 120 "$browser" "${flags[@]}" --user-data-dir="$work/p2" \
    --virtual-time-budget=10000 --dump-dom "file://$page" >"$work/dom.html" 2>"$work/dom.log" || {
    echo "chromium failed to dump the DOM of $page:" >&2
    tail -20 "$work/dom.log" >&2
    exit 1
}

python3 - "$shot" "$work/dom.html" "$page" <<'EOF'
import re, struct, sys, zlib

shot, dom_path, page = sys.argv[1:4]

def read_png(path):
    data = open(path, 'rb').read()
    if data[:8] != b'\x89PNG\r\n\x1a\n':
        sys.exit(f"{path}: not a PNG")
    pos, idat, w = 8, b'', None
    while pos < len(data):
        n, kind = struct.unpack('>I4s', data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + n]
        if kind == b'IHDR':
            w, h, depth, ctype, _, _, interlace = struct.unpack('>IIBBBBB', body)
            if depth != 8 or ctype not in (2, 6) or interlace:
                sys.exit(f"{path}: unsupported PNG (depth {depth}, colour type {ctype}, interlace {interlace})")
            bpp = 3 if ctype == 2 else 4
        elif kind == b'IDAT':
            idat += body
        pos += 12 + n
    raw = zlib.decompress(idat)
    stride = w * bpp
    rows, prev, i = [], bytearray(stride), 0
    for _ in range(h):
        f = raw[i]; line = bytearray(raw[i + 1:i + 1 + stride]); i += 1 + stride
        for x in range(stride):
            a = line[x - bpp] if x >= bpp else 0
            b = prev[x]
            c = prev[x - bpp] if x >= bpp else 0
            if f == 1: line[x] = (line[x] + a) & 255
            elif f == 2: line[x] = (line[x] + b) & 255
            elif f == 3: line[x] = (line[x] + (a + b) // 2) & 255
            elif f == 4:
                p = a + b - c; pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                line[x] = (line[x] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
        rows.append(bytes(line)); prev = line
    return w, h, bpp, rows

w, h, bpp, rows = read_png(shot)
colours, ink = set(), 0
for r in rows[::2]:
    for x in range(0, w * bpp, bpp * 2):
        px = r[x:x + 3]
        colours.add(px)
        if px != b'\xff\xff\xff':
            ink += 1
sampled = (len(rows[::2])) * len(range(0, w * bpp, bpp * 2))
frac = ink / sampled
if frac < 0.02 or len(colours) < 16:
    sys.exit(f"{page}: screenshot looks blank ({frac:.1%} non-white, {len(colours)} colours)")

dom = open(dom_path, encoding='utf-8', errors='replace').read()
imgs = re.findall(r'<img\b[^>]*>', dom)
broken = [m for m in imgs if 'data-broken="1"' in m]
if broken:
    sys.exit(f"{page}: {len(broken)} of {len(imgs)} images failed to load, e.g. {broken[0][:200]}")
if '<body' not in dom:
    sys.exit(f"{page}: DOM dump has no body")
print(f"OK {page}: {w}x{h} screenshot, {frac:.1%} non-white, {len(colours)} colours; {len(imgs)} images, none broken")
EOF
