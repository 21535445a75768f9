#!/usr/bin/env bash
# Build Velvet and run `velvet demo` on its built-in defaults: the Cornell-box materials are
# generated and fitted into the cache on first run (then reused), and demo.png is written here.
set -euo pipefail
here="$(pwd)"
cd "$(dirname "$0")/.."
if ! command -v cargo >/dev/null; then
    echo "error: cargo not found; install the Rust toolchain (https://rustup.rs)" >&2
    exit 1
fi
scripts/deps.sh
cargo build --release --locked -p velvet
cd "$here"
exec "$(dirname "$0")/../target/release/velvet" demo "$@"
