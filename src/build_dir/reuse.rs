//! Reuse by digest, the rule every stage (and `plan`'s forecast) follows: a product of the
//! build folder records the digest of the text naming everything it was made from (inputs'
//! digests, settings, format version); a rebuild keeps it when the digest it would make it
//! from is the same and its files are all there, and makes it again otherwise.

use crate::error::Result;

/// The digest that keys a product: BLAKE3 of `text` (everything it is made from), 32 hex
/// digits.
pub fn digest(text: &str) -> String {
    blake3::hash(text.as_bytes()).to_hex()[..32].to_string()
}

/// The shorter digest a content file's name carries instead of a record
/// (`tiles/<node>-<digest>.glb`, reused while a file of that name exists): 16 hex digits.
pub fn name_digest(text: &str) -> String {
    blake3::hash(text.as_bytes()).to_hex()[..16].to_string()
}

/// A product the last build recorded, with the digest of what it was made from.
pub trait Recorded {
    /// The digest it was made from ([`digest`]).
    fn digest(&self) -> &str;
}

/// Whether `prev` (the last build's product, if any) stands for one made from `digest`: it
/// was made from the same, and `complete` says its files are all there.
pub fn reusable<T: Recorded + ?Sized>(
    prev: Option<&T>,
    digest: &str,
    complete: impl FnOnce(&T) -> bool,
) -> bool {
    prev.is_some_and(|p| p.digest() == digest && complete(p))
}

/// The last build's product when [`reusable`], else what `make` makes; and whether it was
/// reused.
pub fn reuse_or_make<T: Recorded + Clone>(
    prev: Option<&T>,
    digest: &str,
    complete: impl FnOnce(&T) -> bool,
    make: impl FnOnce() -> Result<T>,
) -> Result<(T, bool)> {
    match prev {
        Some(p) if reusable(Some(p), digest, complete) => Ok((p.clone(), true)),
        _ => make().map(|made| (made, false)),
    }
}

impl Recorded for super::MeshEntry {
    fn digest(&self) -> &str {
        &self.digest
    }
}

impl Recorded for super::LodNode {
    fn digest(&self) -> &str {
        &self.digest
    }
}

impl Recorded for super::Part {
    fn digest(&self) -> &str {
        &self.digest
    }
}

impl Recorded for super::TreeLayer {
    fn digest(&self) -> &str {
        &self.digest
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Clone, Debug, PartialEq)]
    struct Made(String, u32);
    impl Recorded for Made {
        fn digest(&self) -> &str {
            &self.0
        }
    }

    /// Kept only when made from the same and complete; made again otherwise.
    #[test]
    fn reuses_only_the_same_and_complete() {
        let d = digest("tile 3 settings a");
        assert_eq!(d.len(), 32);
        assert_ne!(d, digest("tile 3 settings b"));
        let prev = Made(d.clone(), 1);
        let make = || Ok(Made(d.clone(), 2));
        let run = |p: Option<&Made>, digest: &str, complete: bool| {
            reuse_or_make(p, digest, |_| complete, make).unwrap()
        };
        assert_eq!(run(Some(&prev), &d, true), (prev.clone(), true));
        assert!(!run(Some(&prev), &d, false).1);
        assert!(!run(Some(&prev), &digest("other"), true).1);
        assert_eq!(run(None, &d, true), (Made(d.clone(), 2), false));
    }
}
