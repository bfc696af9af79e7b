#!/usr/bin/env bash
# `make test`: every test of the workspace, never stopping at the first
# failure, under cargo-nextest (each test a process of its own, both
# processors kept busy across the test binaries: the profile is
# .config/nextest.toml).
set -euo pipefail
cd "$(dirname "$0")/.."
export REQUIRE_QEMU=1
# The unit's firmware image for the QEMU tests (device/tests/firmware.rs
# builds it if it is not, but then inside a test, its time a test's)
(cd firmware && cargo build --release --locked -q -p dissector-unit-qemu)
# The integration binaries (`it`) assume what nextest gives: each test a
# process of its own (run all of the console's `it` tests in one `cargo
# test` process and the hostile-input tests fail: a defect left open, see
# ARCHITECTURE.md, Cross-cutting). scripts/ensure-deps.sh installs nextest
# where the machine lacks it.
exec cargo nextest run --workspace --all-targets --locked "$@"
