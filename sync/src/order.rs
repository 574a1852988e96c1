//! Where automerge puts an insert into a list, computed beside it: a replica or the relay places
//! the ops of an arriving change in the op list at once and hands the change to automerge later,
//! with others, in one call (automerge's cost per call dominates; see [`crate::SessionDoc`]).
//!
//! Automerge's lists are RGA: an element is inserted after a reference element (or at the head)
//! and carries its op id, a Lamport timestamp (counter, then actor bytes). A new element goes
//! after its reference, past every element with a greater id, and before the first with a smaller
//! one. Everything inserted after an element has a greater counter than it, so the greater ids
//! skipped are exactly the concurrent inserts after the same reference and what was inserted after
//! those; the first smaller id is where the reference's subtree of newer elements ends. The result
//! does not depend on the order changes arrive in, which is why replicas converge.
//! `tests/doc.rs` checks the placement against automerge's own on concurrent inserts from many
//! actors.

use std::cmp::Ordering;
use std::collections::BTreeMap;

/// An element of a list: automerge's op id of its insert, the actor interned in [`Actors`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Elem {
    pub(crate) counter: u64,
    pub(crate) actor: u32,
}

/// The actors seen, numbered in the order they were met (the order of ids uses their bytes).
#[derive(Debug, Default, Clone)]
pub(crate) struct Actors {
    bytes: Vec<Box<[u8]>>,
    index: BTreeMap<Box<[u8]>, u32>,
}

impl Actors {
    /// The element `counter` of `actor`.
    pub(crate) fn elem(&mut self, counter: u64, actor: &[u8]) -> Elem {
        let actor = match self.index.get(actor) {
            Some(&i) => i,
            None => {
                // More actors than u32 counts cannot occur in a document that fits in memory.
                let i = u32::try_from(self.bytes.len()).unwrap_or(u32::MAX);
                self.bytes.push(actor.into());
                self.index.insert(actor.into(), i);
                i
            }
        };
        Elem { counter, actor }
    }

    /// The element `counter` of `actor`, if that actor was met.
    pub(crate) fn find(&self, counter: u64, actor: &[u8]) -> Option<Elem> {
        self.index.get(actor).map(|&actor| Elem { counter, actor })
    }

    /// The bytes of an element's actor.
    pub(crate) fn bytes(&self, e: Elem) -> Option<&[u8]> {
        self.bytes.get(e.actor as usize).map(|b| &b[..])
    }

    /// Automerge's order of op ids: the counter, then the actor's bytes.
    pub(crate) fn cmp(&self, a: Elem, b: Elem) -> Ordering {
        a.counter.cmp(&b.counter).then_with(|| {
            if a.actor == b.actor {
                Ordering::Equal
            } else {
                let bytes = |e: Elem| self.bytes.get(e.actor as usize).map(|b| &b[..]);
                bytes(a).cmp(&bytes(b))
            }
        })
    }
}

/// The index a new element `new` gets when inserted after `after` (`None`: at the head) into a
/// list of `len` elements, element `i` being `at(i)`; `None` when `after` is not in the list. The
/// reference is looked for from the end (appends are the usual case).
pub(crate) fn place(
    len: usize,
    at: impl Fn(usize) -> Elem,
    after: Option<Elem>,
    new: Elem,
    actors: &Actors,
) -> Option<usize> {
    let mut i = match after {
        None => 0,
        Some(a) => (0..len).rev().find(|&i| at(i) == a)? + 1,
    };
    while i < len && actors.cmp(at(i), new) == Ordering::Greater {
        i += 1;
    }
    Some(i)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_newer_concurrent_insert_goes_first_and_keeps_what_follows_it() {
        let mut actors = Actors::default();
        let a = actors.elem(1, b"a");
        let (x, y) = (actors.elem(5, b"x"), actors.elem(5, b"y"));
        // [a], then y (5, "y") after a, then z (6, "x") after y: [a, y, z].
        let z = actors.elem(6, b"x");
        let list = [a, y, z];
        let at = |i: usize| list[i];
        // x (5, "x") after a, concurrent with y: y's id is greater, so x goes after y and z.
        assert_eq!(place(3, at, Some(a), x, &actors), Some(3));
        // w (7, "a") after a: newest, right after a.
        let w = actors.elem(7, b"a");
        assert_eq!(place(3, at, Some(a), w, &actors), Some(1));
        // At the head, before a (older).
        assert_eq!(place(3, at, None, w, &actors), Some(0));
        // An unknown reference.
        assert_eq!(place(3, at, Some(w), x, &actors), None);
    }
}
