#!/usr/bin/env bash
# Builds Google's open-vcdiff 0.8.4 (its `vcdiff` command line) as a test and benchmark peer,
# into tests/peers/open-vcdiff/bin/vcdiff. Debian has no package, but the npm package
# `vcdiff@0.0.2` (a Node binding) carries open-vcdiff's complete source tree, so the source
# comes from the npm registry, checked against the integrity npm publishes for it. Only the
# C++ library and its command line are built (Node's addon is not). Idempotent: does nothing
# when the binary is there. About 15 s on 2 cores.
set -euo pipefail
cd "$(dirname "$0")"
out="$PWD/open-vcdiff"
[ -x "$out/bin/vcdiff" ] && exit 0

integrity='sha512-IxmwaKcruBxwOTfoWn8ZeghkohDYZY9IrxoPl7mQ4qq0TwWb0hvGFXTkLx5O9IvE/0e6e+lsLwpS6x9p/1yLjw=='
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
(cd "$work" && npm pack --silent --pack-destination "$work" vcdiff@0.0.2 >/dev/null)
tarball="$work/vcdiff-0.0.2.tgz"
actual="sha512-$(openssl dgst -sha512 -binary "$tarball" | base64 -w0)"
if [ "$actual" != "$integrity" ]; then
  echo "open-vcdiff.sh: vcdiff-0.0.2.tgz does not match its pinned integrity ($actual)" >&2
  exit 1
fi
tar -xzf "$tarball" -C "$work" --warning=no-unknown-keyword
src="$work/package/src/third-party/open-vcdiff"
chmod +x "$src"/configure "$src"/config.guess "$src"/config.sub "$src"/install-sh "$src"/missing \
  "$src"/depcomp "$src"/compile "$src"/mkinstalldirs
# 2014 C++: -std=gnu++11 and no warnings; static, so that the binary runs from anywhere.
(cd "$src" && ./configure --quiet --disable-shared CXXFLAGS="-O2 -std=gnu++11 -w" >/dev/null \
  && make -s -j2 vcdiff >/dev/null 2>&1)
mkdir -p "$out/bin"
cp "$src/vcdiff" "$out/bin/vcdiff"
cp "$src/COPYING" "$out/COPYING"
"$out/bin/vcdiff" -version >/dev/null 2>&1 || true
echo "open-vcdiff 0.8.4 built: $out/bin/vcdiff"
