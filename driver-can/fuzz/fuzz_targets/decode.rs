//! Fuzzes the frame decoder: any identifier and any data must decode or give a typed error
//! (never panic), and every frame that decodes must encode back to exactly the same bytes
//! (the encoding is canonical: there is one frame per message).
#![no_main]

use driver_can::protocol::{self, Frame, Message};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|input: &[u8]| {
    if input.len() < 2 {
        return;
    }
    // Two bytes of identifier (all 16 bits: ids above 0x7FF must be rejected too), then data.
    let id = u32::from(u16::from_le_bytes([input[0], input[1]]));
    let data = &input[2..];
    match protocol::decode(id, data) {
        Ok(msg) => {
            let f = msg.encode();
            assert_eq!(u32::from(f.id), id, "{msg:?}");
            assert_eq!(f.payload(), data, "{msg:?}");
            assert_eq!(Message::decode(&f), Ok(msg));
        }
        Err(e) => {
            assert!(!e.kind().is_empty() && !e.to_string().is_empty());
        }
    }
    // The frame form too, including a length byte the kernel would never deliver.
    let mut d = [0u8; 8];
    let n = data.len().min(8);
    d[..n].copy_from_slice(&data[..n]);
    let f = Frame { id: id as u16, len: input[1], data: d };
    let _ = Message::decode(&f);
});
