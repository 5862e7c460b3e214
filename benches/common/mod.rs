//! What the benches share.

/// A seeded xorshift64 stream of uniform numbers in [0, 1): the same inputs on every machine
/// without a dependency for it.
pub fn uniform() -> impl FnMut() -> f32 {
    let mut s = 0x2545_f491_4f6c_dd1du64;
    move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f32 / (1u64 << 53) as f32
    }
}

/// The word after `name` on the command line (`--seconds 3`), if any.
pub fn flag(name: &str) -> Option<String> {
    let mut args = std::env::args().skip_while(|a| a != name);
    args.next().and(args.next())
}
