//! The chunks of an MCAP file's bytes, for tests that damage one: (offset,
//! body length) of each top-level chunk record (opcode 0x06), walked record
//! by record (opcode u8, length u64) up to the data section's end (0x0f).

pub fn chunks(bytes: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut at = 8;
    while at + 9 <= bytes.len() && bytes[at] != 0x0f {
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        if bytes[at] == 0x06 {
            out.push((at, len));
        }
        at += 9 + len;
    }
    out
}
