//! Entry point of the MCAP fuzz target (`tests/fuzz`) and of its bounded pass in the test
//! suite: arbitrary bytes as a recording, read by the recovering walker and the loader, then
//! rewritten by `annotate` (with `--repair`): never a panic, and what annotate writes reads
//! back undamaged with every message it kept.

use crate::annotate::{Edit, apply};
use shared::recording::load_bytes;

/// True when the input loaded as a recording and annotate rewrote it.
pub fn mcap(data: &[u8]) -> bool {
    let Ok(loaded) = load_bytes("fuzz.mcap", data) else {
        return false;
    };
    for d in loaded.vehicles.values() {
        let _ = d.stamp_range_ns();
    }
    let dir = std::env::temp_dir().join(format!("spinatt-fuzz-{}", std::process::id()));
    if std::fs::create_dir_all(&dir).is_err() {
        return false;
    }
    let path = dir.join("in.mcap");
    let _ = std::fs::remove_file(dir.join("in.mcap.bak"));
    if std::fs::write(&path, data).is_err() {
        return false;
    }
    if let Ok(r) = apply(&path, &Edit::Auto { vehicle: None }, true) {
        let back = shared::recording::load(&path)
            .unwrap_or_else(|e| panic!("annotate wrote a file that does not load: {e}"));
        assert!(
            back.facts.damage.is_none(),
            "annotate wrote a damaged file: {:?}",
            back.facts.damage
        );
        assert_eq!(back.facts.messages, r.messages);
        return true;
    }
    false
}
