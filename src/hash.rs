//! A stable 64-bit hash (the same on every platform and Rust version, unlike `DefaultHasher`):
//! the cache files' keys and the reuse of decoded data between an animation's frames.

use std::io::Write;

/// A fast 64-bit hash over a byte stream (word-wise SplitMix mixing). A clone finishes the
/// stream so far while the original goes on (a prefix's hash and the whole one's in one pass).
#[derive(Clone)]
pub struct StableHasher {
    h: u64,
    buf: [u8; 8],
    n: usize,
    len: u64,
}

impl Default for StableHasher {
    fn default() -> Self {
        StableHasher {
            h: 0x243F_6A88_85A3_08D3,
            buf: [0; 8],
            n: 0,
            len: 0,
        }
    }
}

impl StableHasher {
    pub fn new() -> Self {
        Self::default()
    }
    fn word(&mut self, w: u64) {
        self.h = crate::sampling::hash_u64(self.h ^ w).wrapping_add(self.h.rotate_left(23));
    }
    pub fn finish(mut self) -> u64 {
        if self.n > 0 {
            let mut b = [0u8; 8];
            b[..self.n].copy_from_slice(&self.buf[..self.n]);
            self.word(u64::from_le_bytes(b));
        }
        let len = self.len;
        self.word(len);
        self.h
    }
}

impl Write for StableHasher {
    fn write(&mut self, data: &[u8]) -> std::io::Result<usize> {
        self.len += data.len() as u64;
        let mut d = data;
        if self.n > 0 {
            let take = (8 - self.n).min(d.len());
            self.buf[self.n..self.n + take].copy_from_slice(&d[..take]);
            self.n += take;
            d = &d[take..];
            if self.n == 8 {
                let w = u64::from_le_bytes(self.buf);
                self.word(w);
                self.n = 0;
            }
        }
        let mut chunks = d.chunks_exact(8);
        for c in &mut chunks {
            self.word(u64::from_le_bytes(c.try_into().unwrap()));
        }
        let rest = chunks.remainder();
        self.buf[..rest.len()].copy_from_slice(rest);
        self.n = rest.len();
        Ok(data.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// The hash of several byte slices, each with its length (so that the parts' boundaries count).
pub fn slices_hash(parts: &[&[u8]]) -> u64 {
    let mut h = StableHasher::new();
    for p in parts {
        h.write_all(&(p.len() as u64).to_le_bytes())
            .and_then(|_| h.write_all(p))
            .expect("hashing cannot fail");
    }
    h.finish()
}
