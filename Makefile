# The two commands of the README. Each first checks for the system packages
# the build needs and installs what is missing.
.PHONY: run test soak bench deps rtcheck imports fuzz firmware frame-compare

deps:
	@bash scripts/ensure-deps.sh

# The console (demo mode when no hardware is configured).
run: deps
	cargo run --release --locked -p dissector-console

# Every test of the workspace: unit, property, integration (the real binary),
# each benchmark once as a smoke test, and the console against the unit's
# firmware in QEMU (device/tests/firmware.rs: REQUIRE_QEMU makes a missing
# QEMU a failure, not a skip). Under cargo-nextest (the machine's), each
# test a process of its own, both processors busy; without it, cargo test.
# Never stops at the first failure: one run shows them all.
test: deps
	@bash scripts/test.sh

# The long versions of the tests that have one (SOAK=1), in a release
# build, with their figures printed: a hundred power cycles in process and
# a hundred restarts of the sim process, 20 000 cases of each fuzz property,
# then the protocol decoder's million frames and the hostile inputs.
FUZZ_CASES ?= 20000
soak: deps
	SOAK=1 FUZZ_CASES=$(FUZZ_CASES) cargo nextest run --release --locked -p dissector-console --test it \
	  --success-output immediate -E 'test(/^power_cycle::/) | test(/^fuzz::/) | test(/^hostile::/)'
	cargo nextest run --release --locked -p dissector-device --test it --success-output immediate -E 'test(/^protocol_fuzz::/)'

# The unit's firmware, both targets (firmware/, its own workspace, built for
# thumbv7em-none-eabihf): the QEMU mps2-an386 image and the STM32G474 board;
# then their flash and RAM sizes.
firmware: deps
	cd firmware && cargo build --release --locked
	@bash scripts/firmware-size.sh

# Speed figures: criterion groups, then per-solve percentiles.
bench: deps
	cargo bench --locked -p dissector-core --bench kinematics

# The frame-cost benchmark of an earlier build beside this one's, in one run
# (OLD: a commit; ROUNDS of each, alternating).
OLD ?= HEAD~1
ROUNDS ?= 3
frame-compare: deps
	@bash scripts/frame-cost-compare.sh $(OLD) $(ROUNDS)

# Is this computer fit to run the control loop without overruns? A minute
# of cyclictest on the control thread's processor at the loop's period.
rtcheck:
	@bash scripts/rtcheck.sh 60 1000

# The import graph of app/src by folder, checked against its layers
# (tests/architecture.rs: no circle, nothing imported upward).
imports:
	cargo test --locked -p dissector-console --test it -- --nocapture architecture::

# The fuzz suite at length (part of `make soak`).
fuzz: deps
	FUZZ_CASES=$(FUZZ_CASES) cargo nextest run --release --locked -p dissector-console --test it --success-output immediate -E 'test(/^fuzz::/)'
