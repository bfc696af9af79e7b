#!/usr/bin/env bash
# `make test`: every test of the workspace, never stopping at the first
# failure. Under cargo-nextest when the machine has it (each test a process
# of its own, both processors kept busy across the test binaries: the
# profile is .config/nextest.toml), else under cargo test.
set -euo pipefail
cd "$(dirname "$0")/.."
export REQUIRE_QEMU=1
# The unit's firmware image for the QEMU tests (device/tests/firmware.rs
# builds it if it is not, but then inside a test, its time a test's)
(cd firmware && cargo build --release --locked -q -p dissector-unit-qemu)
if cargo nextest --version >/dev/null 2>&1; then
  exec cargo nextest run --workspace --all-targets --locked "$@"
fi
echo "test: cargo-nextest not found; running cargo test" >&2
exec cargo test --workspace --all-targets --locked --no-fail-fast "$@"
