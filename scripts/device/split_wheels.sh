#!/usr/bin/env bash
# Re-splits the wheel bundle of ../shared/tools/gpu-wheels.sh (three 60-MB parts in .gpu1..3) into
# N parts, one per folder .gpu1 .. .gpuN (git-ignored), so that each device call carries one part
# beside the working tree: a call carries 64 MiB (67.1 MB) in all, tree included.
#
# Usage, from the project root, after gpu-wheels.sh:  bash scripts/device/split_wheels.sh [--xz] [N]
# N defaults to the fewest parts that leave 3 MB of the 64 MiB free beside the working tree (tracked
# and untracked-not-ignored files). Split again whenever the tree grows: old parts may no longer fit.
# --xz installs the wheels here into one site folder (pip --target, cp312) and packs it with xz:
# 121 MB instead of 177 MB (two calls instead of three beside a small tree), at ~30 min of CPU on
# a busy 2-core machine (pip from $PYTHON, default python3); its unpack.sh extracts it to /tmp/site.
# Then one call per part, back to back (the machine goes back 30 s after a call):
#   run(command="mkdir -p /tmp/w && cp .gpuK/part.* /tmp/w/", carry=[".gpuK"])   for K = 1 .. N-1
#   run(command="bash .gpuN/unpack.sh && <command>", carry=[".gpuN", ...])
set -euo pipefail
xz=0
if [ "${1:-}" = "--xz" ]; then xz=1; shift; fi
[ -d .git ] || { echo "run this from the project root (the folder with .git)" >&2; exit 2; }
[ -f .gpu3/unpack.sh ] && [ -f .gpu1/part.0 ] || {
  echo "no bundle in .gpu1..3: run bash ../shared/tools/gpu-wheels.sh first" >&2; exit 2; }
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
cat .gpu1/part.0 .gpu2/part.1 .gpu3/part.2 > "$work/bundle.tar"
if [ "$xz" -eq 1 ]; then
  # the wheels installed once here, for the device's Python 3.12, then the folder packed with xz
  tar -xf "$work/bundle.tar" -C "$work" && rm "$work/bundle.tar"
  plat=()
  for p in manylinux_2_28_x86_64 manylinux_2_27_x86_64 manylinux_2_17_x86_64 manylinux2014_x86_64 \
    manylinux1_x86_64 manylinux_2_5_x86_64; do plat+=(--platform "$p"); done
  "${PYTHON:-python3}" -m pip install -q --no-index --no-deps --no-compile --target "$work/site" --python-version 3.12 \
    --implementation cp --only-binary=:all: "${plat[@]}" "$work"/bundle/wheels/*.whl
  [ ! -d "$work/bundle/site" ] || cp -r "$work/bundle/site/." "$work/site/"
  tar -cf - -C "$work/site" . | xz -T0 -6 > "$work/bundle.tar"
  rm -rf "$work/bundle" "$work/site"
  cat > "$work/unpack.sh" <<'EOF'
# runs on the device machine, from the project root, in the last of the calls (split_wheels.sh --xz)
set -e
w=${W:-/tmp/w}; site=${SITE:-/tmp/site}
mkdir -p "$w" "$site" && cp .gpu*/part.* "$w/" 2>/dev/null || true
cat "$w"/part.* > "$w/site.tar.xz" && rm -f "$w"/part.*
python3 -c "import sys, tarfile; tarfile.open(sys.argv[1], 'r:xz').extractall(sys.argv[2])" "$w/site.tar.xz" "$site"
rm -f "$w/site.tar.xz"
python3 -c "import sys; sys.path.insert(0, sys.argv[1]); import warp, mujoco, mujoco_warp, rsl_rl, trimesh; print('gpu bundle ready: warp', warp.__version__, 'mujoco', mujoco.__version__)" "$site"
EOF
else
  cp .gpu3/unpack.sh "$work/"
fi
bundle=$(stat -c %s "$work/bundle.tar")
# what a call carries besides its part: tracked files and untracked ones git does not ignore (a new
# result folder counts as soon as it is written); the wheel folders themselves travel as carry. A
# tracked file moved out of the checkout (results/ set aside for the calls) does not travel: stat
# skips it, and its failure must not end the script (set -e, pipefail)
tree=$(git ls-files -z --cached --others --exclude-standard -- . ':(exclude).gpu*' \
  | { xargs -0 -r stat -c %s 2>/dev/null || true; } | awk '{s+=$1} END {print s+0}')
room=$(( 67108864 - tree - 3000000 ))
[ "$room" -gt 5000000 ] || { echo "the working tree ($tree bytes) leaves no room for a wheel part" >&2; exit 2; }
n=${1:-$(( (bundle + room - 1) / room ))}
[[ "$n" =~ ^[1-9][0-9]?$ ]] || { echo "N must be a whole number 1-99, got '$n'" >&2; exit 2; }
size=$(( (bundle + n - 1) / n ))
[ "$size" -le "$room" ] || { echo "$n parts of $size bytes do not fit beside the $tree-byte tree (room $room)" >&2; exit 2; }
(cd "$work" && split -n "$n" -d -a 2 bundle.tar part.)
rm -rf .gpu[0-9]*
k=0
for p in "$work"/part.*; do
  k=$((k + 1))
  mkdir -p ".gpu$k"
  mv "$p" ".gpu$k/"
done
cp "$work/unpack.sh" ".gpu$k/"
grep -qxF '/.gpu*/' .git/info/exclude 2>/dev/null || echo '/.gpu*/' >> .git/info/exclude
echo "$k parts of <= $size bytes in .gpu1 .. .gpu$k (tree $tree bytes); unpack.sh in .gpu$k"
