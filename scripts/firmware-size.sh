#!/usr/bin/env bash
# Flash and RAM of each firmware image (firmware/target/.../release), from
# its ELF sections: flash = vector table + code + read-only data + the
# initial values of .data; RAM = .data + .bss + .uninit (static; the stack
# comes on top, from what is left).
set -euo pipefail
cd "$(dirname "$0")/../firmware"
for elf in target/thumbv7em-none-eabihf/release/dissector-unit-qemu target/thumbv7em-none-eabihf/release/dissector-unit-board; do
  [ -f "$elf" ] || { echo "$elf: not built (make firmware)"; continue; }
  size -A "$elf" | awk -v name="$(basename "$elf")" '
    $1 == ".vector_table" || $1 == ".text" || $1 == ".rodata" { flash += $2 }
    $1 == ".data" { flash += $2; ram += $2 }
    $1 == ".bss" || $1 == ".uninit" { ram += $2 }
    END { printf "%-22s flash %7d bytes (%.1f KiB)   static RAM %7d bytes (%.1f KiB)\n", name, flash, flash / 1024, ram, ram / 1024 }'
done
