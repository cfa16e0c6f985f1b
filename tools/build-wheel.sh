#!/usr/bin/env bash
# Builds the delan wheel with the `delan` command line in it (issue 31): one abi3 wheel for
# CPython >= 3.9 whose `delan` console script is the real CLI (crate delan-bench, binary
# `delan`), so `pip install` of it compiles nothing. It builds the CLI (or takes one
# already built, --cli), copies it into the package as delan/bin/delan, runs maturin and
# prints the wheel's path, alone, on stdout (everything else goes to stderr).
#
#     pip install maturin
#     tools/build-wheel.sh --out dist          # release; prints dist/delan-0.1.0-cp39-abi3-*.whl
#     pip install dist/delan-*.whl
#
# Options:
#   --out DIR        where the wheel goes (default: target/wheels under the target dir)
#   --profile NAME   cargo profile of the CLI and the extension (default: release; CI uses
#                    dev, reusing what `cargo test --workspace` compiled)
#   --cli PATH       bundle this `delan` binary instead of building one (CI: the one
#                    `cargo test --workspace` built, whose features are the workspace's;
#                    a `cargo build -p delan-bench` would compile candle again under others)
# Environment: CARGO_TARGET_DIR (as cargo), MATURIN (default: maturin on PATH).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
profile=release
cli=""
out=""
usage() { sed -n '2,19s/^# \{0,1\}//p' "$0"; }
while (($#)); do
    case "$1" in
        --out) out="${2:?--out needs a directory}"; shift 2 ;;
        --profile) profile="${2:?--profile needs a name}"; shift 2 ;;
        --cli) cli="${2:?--cli needs a path}"; shift 2 ;;
        -h | --help) usage; exit 0 ;;
        *) echo "build-wheel.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
    esac
done
target_dir="${CARGO_TARGET_DIR:-$root/target}"
out="${out:-$target_dir/wheels}"
maturin="${MATURIN:-maturin}"
if ! command -v "$maturin" >/dev/null; then
    echo "build-wheel.sh: no maturin ('$maturin'): pip install maturin" >&2
    exit 2
fi
exe=""
case "$(uname -s)" in MINGW* | MSYS* | CYGWIN*) exe=".exe" ;; esac
if [ -z "$cli" ]; then
    # cargo's directory for a profile: dev builds into debug/, the others into their name.
    dir="$profile"
    [ "$profile" = dev ] && dir=debug
    (cd "$root" && cargo build --profile "$profile" -p delan-bench --bin delan) >&2
    cli="$target_dir/$dir/delan$exe"
fi
if [ ! -f "$cli" ]; then
    echo "build-wheel.sh: no CLI binary at $cli" >&2
    exit 2
fi
# The copy lives only for the build: left behind, a later `pip install ./python` would
# bundle a CLI that no longer matches the sources.
bin_dir="$root/python/delan/bin"
trap 'rm -rf "$bin_dir"' EXIT
rm -rf "$bin_dir"
mkdir -p "$bin_dir"
cp "$cli" "$bin_dir/delan$exe"
chmod 755 "$bin_dir/delan$exe"
mkdir -p "$out"
out="$(cd "$out" && pwd)"
stamp="$(mktemp)"
(cd "$root/python" && CARGO_TARGET_DIR="$target_dir" "$maturin" build --profile "$profile" --out "$out") >&2
# The wheel maturin just wrote (the directory may hold older ones).
wheel="$(find "$out" -maxdepth 1 -name 'delan-*.whl' -newer "$stamp" | head -n 1)"
rm -f "$stamp"
if [ -z "$wheel" ]; then
    echo "build-wheel.sh: maturin wrote no wheel into $out" >&2
    exit 1
fi
echo "$wheel"
