//! embassy-stm32 writes the chip's memory.x (its `memory-x` feature); the
//! linker script is cortex-m-rt's link.x (firmware/.cargo/config.toml).
fn main() {}
