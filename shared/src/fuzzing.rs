//! Entry point of the message-decoder fuzz target (`tests/fuzz`) and of its bounded pass in the
//! test suite: arbitrary bytes as any topic's payload and as a key; never a panic, and what
//! decodes re-encodes to what decodes the same.

use crate::messages::{Decoded, Topic};

/// True when the payload decoded as its topic's message.
pub fn decode(data: &[u8]) -> bool {
    let Some((&pick, payload)) = data.split_first() else {
        return false;
    };
    let topic = Topic::ALL[usize::from(pick) % Topic::ALL.len()];
    let decoded = Decoded::from_json(topic, payload);
    if let Ok(d) = &decoded {
        let h = d.header();
        let again = d.to_json();
        let back = Decoded::from_json(topic, &again)
            .unwrap_or_else(|e| panic!("{topic:?} decoded, re-encoded and failed: {e}"));
        assert_eq!(back.header(), h, "the header survives a round trip");
    }
    if let Ok(text) = std::str::from_utf8(payload) {
        let _ = crate::keys::parse_key(crate::keys::DEFAULT_PREFIX, text);
        let _ = crate::keys::parse_alive(crate::keys::DEFAULT_PREFIX, text);
    }
    decoded.is_ok()
}
