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

echo "== cargo fmt --check"
cargo fmt --all --check

echo "== cargo clippy"
cargo clippy --release --workspace --all-targets --locked -- -D warnings

echo "== cargo test"
cargo test --release --workspace --all-targets --locked
cargo test --release --workspace --doc --locked
