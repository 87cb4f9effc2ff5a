#!/usr/bin/env bash
# Optional browser check of a beltrami HTML report (`--html FILE`), not part of CI:
# loads it in headless Chromium (installed from Debian packages if missing) and fails
# unless the page logs no console error, every image decodes, and every render is not
# blank (sampled on a canvas: at least 1 % of its pixels off the white background and
# at least 10 distinct colours). With a second argument, also saves a screenshot there.
#
#   scripts/check_html.sh /tmp/bunny.html [/tmp/bunny-page.png]
set -euo pipefail
report=${1:?usage: scripts/check_html.sh REPORT.html [SCREENSHOT.png]}
shot=${2:-}
[ -f "$report" ] || { echo "check_html: $report: no such file" >&2; exit 2; }

browser=$(command -v chromium || command -v chromium-browser || true)
if [ -z "$browser" ]; then
  echo "check_html: installing chromium (Debian package)" >&2
  if [ "$(id -u)" -eq 0 ]; then sudo=; else sudo=sudo; fi
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq chromium >/dev/null
  browser=$(command -v chromium)
fi

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
# The report has no script of its own: the check goes into a copy, first thing in its
# <head>, so it sees every error of the page (console.error, uncaught exceptions, images
# that fail to load) and runs its image check once the page has loaded.
cat >"$work/check.js" <<'JS'
<script>
window.__errors = [];
const __consoleError = console.error;
console.error = function (...args) { window.__errors.push(args.join(' ')); __consoleError.apply(console, args); };
window.addEventListener('error', e => { window.__errors.push(e.message || ('failed to load ' + (e.target && (e.target.id || e.target.tagName)))); }, true);
window.addEventListener('load', () => {
  const parts = [];
  let bad = 0;
  const imgs = Array.from(document.images);
  for (const img of imgs) {
    if (!img.complete || img.naturalWidth === 0) { parts.push(img.id + ':not-decoded'); bad++; continue; }
    try {
      const c = document.createElement('canvas');
      c.width = img.naturalWidth; c.height = img.naturalHeight;
      const g = c.getContext('2d');
      g.drawImage(img, 0, 0);
      const d = g.getImageData(0, 0, c.width, c.height).data;
      let set = 0;
      const colours = new Set();
      for (let i = 0; i < d.length; i += 4) {
        if (d[i] !== 255 || d[i + 1] !== 255 || d[i + 2] !== 255) set++;
        if (colours.size < 4096) colours.add((d[i] << 16) | (d[i + 1] << 8) | d[i + 2]);
      }
      const share = set / (c.width * c.height);
      parts.push(`${img.id}:${c.width}x${c.height}:${(100 * share).toFixed(1)}%:${colours.size}colours`);
      if (share < 0.01 || colours.size < 10) bad++;
    } catch (e) { parts.push(img.id + ':' + e.name); bad++; }
  }
  const renders = imgs.filter(i => i.id === 'before' || i.id === 'after').length;
  const errors = window.__errors.length;
  const ok = bad === 0 && renders >= 2 && errors === 0;
  document.title = (ok ? 'CHECK-OK' : 'CHECK-FAIL') + ` errors=${errors} images=${imgs.length} svg=${document.querySelectorAll('svg').length} ` + parts.join(' ');
});
</script>
JS
if grep -q '<head>' "$report"; then
  awk -v f="$work/check.js" '!done && /<head>/ { sub(/<head>/, "<head>\n" ); print; while ((getline line < f) > 0) print line; done = 1; next } { print }' "$report" >"$work/page.html"
else
  cat "$work/check.js" "$report" >"$work/page.html"
fi

flags=(--headless --no-sandbox --disable-gpu --disable-quic --no-first-run
  --disable-background-networking --disable-component-update --disable-sync
  --disable-extensions --enable-logging=stderr --v=0 --virtual-time-budget=20000
  "--user-data-dir=$work/profile")
"$browser" "${flags[@]}" --dump-dom "file://$work/page.html" >"$work/dom.html" 2>"$work/stderr.log" || true
title=$(sed -n 's:.*<title>\(CHECK-[^<]*\)</title>.*:\1:p' "$work/dom.html" | head -n 1)
# Chromium logs the page's console messages as CONSOLE lines (every level as INFO). The
# report has no script and the check logs nothing, so any console message fails it.
console=$(grep -E 'CONSOLE' "$work/stderr.log" || true)
errors=$console
if [ -n "$shot" ]; then
  "$browser" "${flags[@]}" --hide-scrollbars --window-size=1400,2600 "--screenshot=$shot" \
    "file://$(realpath "$report")" >/dev/null 2>&1 || echo "check_html: screenshot failed" >&2
fi

size=$(stat -c %s "$report")
echo "check_html: $report: $size bytes"
echo "check_html: browser: $("$browser" --version 2>/dev/null || echo unknown)"
echo "check_html: page says: ${title:-<no result: the check did not run>}"
if [ -n "$console" ]; then echo "check_html: console:"; printf '  %s\n' "$console"; fi
if [ -z "$title" ] || [ "${title#CHECK-OK}" = "$title" ] || [ -n "$errors" ]; then
  [ -n "$errors" ] && echo "check_html: console messages found"
  echo "check_html: FAIL"
  exit 1
fi
echo "check_html: OK (no console error, every image decoded, renders not blank)"
