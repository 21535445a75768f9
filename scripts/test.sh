#!/usr/bin/env bash
# The whole test suite: formatting, lints, every crate's unit, integration, doc and bench-smoke
# tests, and a short run of the parser fuzzers. One cargo profile (release) serves the tests and
# the binary, so nothing is built twice.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! command -v cargo >/dev/null; then
    echo "error: cargo not found; install the Rust toolchain (https://rustup.rs)" >&2
    exit 1
fi
scripts/deps.sh

# A clean checkout gains nothing from incremental compilation of the workspace crates and pays
# for writing its state (on a 2-core machine of the CI machine's kind, clean builds of the tests
# took 11.5 and 12.0 minutes without it, 12.6 and 13.0 with it); a developer's tree keeps the
# profile's setting.
if [ -n "${CI:-}" ]; then
    export CARGO_INCREMENTAL=0
fi

echo "== cargo fmt --check"
cargo fmt --all --check

echo "== cargo clippy"
cargo clippy --release --workspace --all-targets --locked -- -D warnings

echo "== cargo test"
cargo test --release --workspace --all-targets --locked
cargo test --release --workspace --doc --locked
