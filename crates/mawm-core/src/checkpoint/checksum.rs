//! CRC-32C checksums of checkpoint files, taken from the bytes as they are written and checked
//! against the bytes as they are read, so a flipped bit, a truncated copy or a partial sync is
//! found before anything is loaded. A manifest carries its own checksum in a fixed-width field
//! (`"manifest_crc32c": "crc32c:…"`), computed over its text with that field's digits zeroed.

use std::fs::File;
use std::io::Write;
use std::path::Path;

use crate::error::{MawmError, Result};

/// How a checksum is written: `crc32c:` and eight hex digits.
pub fn of(bytes: &[u8]) -> String {
    format!("crc32c:{:08x}", crc32c::crc32c(bytes))
}

/// The field of a manifest that holds its own checksum, and the value it has while that
/// checksum is computed.
pub const SEAL_KEY: &str = "\"manifest_crc32c\": \"";
/// The seal's value while the manifest's own checksum is computed.
pub const SEAL_BLANK: &str = "crc32c:00000000";

/// Writes `bytes` to `path` and syncs it; returns their checksum.
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<String> {
    let mut f = File::create(path)?;
    f.write_all(bytes)?;
    f.sync_all()?;
    Ok(of(bytes))
}

/// An error for a file whose bytes are not the ones written: it names the file and what it
/// holds.
pub fn damaged(path: &Path, holds: &str, why: impl std::fmt::Display) -> MawmError {
    MawmError::Damaged {
        path: path.to_path_buf(),
        holds: holds.to_string(),
        reason: why.to_string(),
    }
}

/// Checks `bytes` (read from `path`, which holds `holds`) against `expected`.
pub fn verify(path: &Path, holds: &str, bytes: &[u8], expected: &str) -> Result<()> {
    let got = of(bytes);
    if got == expected {
        return Ok(());
    }
    Err(damaged(
        path,
        holds,
        format!(
            "checksum {got} of its {} bytes, {expected} when written",
            bytes.len()
        ),
    ))
}

/// `text` (a manifest with the seal field at [`SEAL_BLANK`]) with its own checksum filled in.
pub fn seal(text: &str) -> Result<String> {
    let at = seal_at(text).ok_or_else(|| MawmError::Checkpoint {
        path: "manifest.json".into(),
        reason: "the manifest has no checksum field to fill".into(),
    })?;
    let sum = of(text.as_bytes());
    Ok(format!(
        "{}{sum}{}",
        &text[..at],
        &text[at + SEAL_BLANK.len()..]
    ))
}

/// Checks a manifest's own checksum: `Ok(true)` when it matches, `Ok(false)` when the
/// manifest has none (written before checksums), an error when it does not match.
pub(crate) fn check_seal(path: &Path, text: &str) -> Result<bool> {
    let Some(at) = seal_at(text) else {
        return Ok(false);
    };
    let stored = &text[at..at + SEAL_BLANK.len()];
    let blank = format!(
        "{}{SEAL_BLANK}{}",
        &text[..at],
        &text[at + SEAL_BLANK.len()..]
    );
    verify(path, "the checkpoint's manifest", blank.as_bytes(), stored).map(|()| true)
}

/// Where the seal's value starts in `text`, if it has one of the right width.
fn seal_at(text: &str) -> Option<usize> {
    let at = text.find(SEAL_KEY)? + SEAL_KEY.len();
    let value = text.get(at..at + SEAL_BLANK.len())?;
    (value.starts_with("crc32c:") && text.get(at + SEAL_BLANK.len()..)?.starts_with('"'))
        .then_some(at)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_checksum_is_crc32c() {
        // The CRC-32C check value.
        assert_eq!(of(b"123456789"), "crc32c:e3069283");
    }

    #[test]
    fn a_sealed_manifest_verifies_and_any_changed_byte_is_found() {
        let text = format!("{{\n  \"a\": 1,\n  {SEAL_KEY}{SEAL_BLANK}\",\n  \"b\": [2, 3]\n}}");
        let sealed = seal(&text).unwrap();
        assert_ne!(sealed, text);
        let p = Path::new("m.json");
        assert!(check_seal(p, &sealed).unwrap());
        for i in [3, sealed.len() - 3] {
            let mut bytes = sealed.clone().into_bytes();
            bytes[i] ^= 0x04;
            let bad = String::from_utf8(bytes).unwrap();
            let e = check_seal(p, &bad).unwrap_err().to_string();
            assert!(e.contains("m.json") && e.contains("manifest"), "{e}");
        }
        assert!(
            !check_seal(p, "{\"a\": 1}").unwrap(),
            "no seal: unverifiable"
        );
        assert!(verify(p, "x", b"abc", &of(b"abc")).is_ok());
        assert!(verify(p, "x", b"abd", &of(b"abc")).is_err());
    }
}
