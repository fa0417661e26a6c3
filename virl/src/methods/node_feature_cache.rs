//! [`NodeFeatureCache`]: ResNet features of node images seen in the last two calls, keyed on
//! the exact image.
//!
//! A frozen VIRL model (the reward path) embeds frame after frame in which most objects did not
//! move: the goal's node is the same in every frame of an episode, and a debris nobody touches
//! has a byte-identical masked crop from one step to the next. A node image is zero outside its
//! non-zero bounding box, so the key is the image size, that box and the bits of the values
//! inside it; lookups compare the whole key after the hash, so a hit returns the features the
//! same image was given before (the network is a pure function of its input). Entries not used
//! in the current or the previous call are dropped, which bounds the cache by two calls' nodes.

use std::collections::HashMap;

/// The bounding box of a `(3, h, w)` image's non-zero values and the value bits inside it.
fn key_of(image: &[f32], h: usize, w: usize) -> Vec<u32> {
    let (mut y0, mut y1, mut x0, mut x1) = (usize::MAX, 0, usize::MAX, 0);
    for ch in 0..3 {
        for y in 0..h {
            let row = &image[(ch * h + y) * w..(ch * h + y + 1) * w];
            if let Some(first) = row.iter().position(|&v| v != 0.0) {
                let last = row.iter().rposition(|&v| v != 0.0).unwrap_or(first);
                (y0, y1, x0, x1) = (y0.min(y), y1.max(y + 1), x0.min(first), x1.max(last + 1));
            }
        }
    }
    let mut key = vec![h as u32, w as u32];
    if y0 == usize::MAX {
        return key; // all zero
    }
    key.extend([y0 as u32, y1 as u32, x0 as u32, x1 as u32]);
    key.reserve(3 * (y1 - y0) * (x1 - x0));
    for ch in 0..3 {
        for y in y0..y1 {
            key.extend(image[(ch * h + y) * w + x0..(ch * h + y) * w + x1].iter().map(|v| v.to_bits()));
        }
    }
    key
}

/// A fast non-cryptographic hash of the key words (FxHash's multiply-rotate).
fn hash_of(key: &[u32]) -> u64 {
    key.iter().fold(key.len() as u64, |h, &v| (h.rotate_left(5) ^ u64::from(v)).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95))
}

#[derive(Debug)]
struct Entry {
    key: Vec<u32>,
    features: Vec<f32>,
    used: u64,
}

/// Node features by exact node image (module docs).
#[derive(Debug, Default)]
pub struct NodeFeatureCache {
    entries: HashMap<u64, Vec<Entry>>,
    generation: u64,
    hits: u64,
    misses: u64,
}

/// The keys of one call's node images and which of them the cache already holds.
#[derive(Debug)]
pub(crate) struct Lookup {
    keys: Vec<(u64, Vec<u32>)>,
    /// Per node: the cached features, or `None` to compute.
    pub(crate) found: Vec<Option<Vec<f32>>>,
    /// Per node not found: the earlier node of this call with the same image, if any (compute
    /// that one only).
    pub(crate) same_as: Vec<Option<usize>>,
}

impl NodeFeatureCache {
    /// Hits and misses so far (nodes).
    pub fn stats(&self) -> (u64, u64) {
        (self.hits, self.misses)
    }

    /// Starts a call: looks up each `(3, h, w)` image.
    pub(crate) fn lookup(&mut self, images: &[&[f32]], h: usize, w: usize) -> Lookup {
        self.generation += 1;
        let generation = self.generation;
        let mut keys: Vec<(u64, Vec<u32>)> = Vec::with_capacity(images.len());
        let mut found = Vec::with_capacity(images.len());
        let mut same_as = Vec::with_capacity(images.len());
        // misses of this call by hash: later copies of the same image reuse the first
        let mut pending: HashMap<u64, Vec<usize>> = HashMap::new();
        for (i, im) in images.iter().enumerate() {
            let key = key_of(im, h, w);
            let hash = hash_of(&key);
            let hit = self.entries.get_mut(&hash).and_then(|bucket| bucket.iter_mut().find(|e| e.key == key));
            let hit = hit.map(|e| {
                e.used = generation;
                e.features.clone()
            });
            let twin = if hit.is_some() {
                None
            } else {
                let earlier = pending.entry(hash).or_default();
                let twin = earlier.iter().copied().find(|&j| keys[j].1 == key);
                if twin.is_none() {
                    earlier.push(i);
                }
                twin
            };
            found.push(hit);
            same_as.push(twin);
            keys.push((hash, key));
        }
        let misses = same_as.iter().zip(&found).filter(|(t, f)| t.is_none() && f.is_none()).count() as u64;
        self.hits += images.len() as u64 - misses;
        self.misses += misses;
        Lookup { keys, found, same_as }
    }

    /// Ends a call: stores the computed features of the nodes that were missing and drops the
    /// entries not used in this call or the one before.
    pub(crate) fn store(&mut self, lookup: Lookup, computed: impl IntoIterator<Item = (usize, Vec<f32>)>) {
        let generation = self.generation;
        let mut keys: Vec<Option<(u64, Vec<u32>)>> = lookup.keys.into_iter().map(Some).collect();
        for (node, features) in computed {
            let Some((hash, key)) = keys.get_mut(node).and_then(Option::take) else { continue };
            let bucket = self.entries.entry(hash).or_default();
            if !bucket.iter().any(|e| e.key == key) {
                bucket.push(Entry { key, features, used: generation });
            }
        }
        self.entries.retain(|_, bucket| {
            bucket.retain(|e| e.used + 1 >= generation);
            !bucket.is_empty()
        });
    }

    /// Nodes held.
    pub fn len(&self) -> usize {
        self.entries.values().map(Vec::len).sum()
    }

    /// Whether it holds nothing.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(h: usize, w: usize, at: (usize, usize), v: f32) -> Vec<f32> {
        let mut im = vec![0f32; 3 * h * w];
        im[at.0 * w + at.1] = v;
        im[2 * h * w + at.0 * w + at.1] = v / 2.0;
        im
    }

    #[test]
    fn keys_tell_apart_position_value_and_size_and_entries_live_two_calls() {
        let (a, b, c) = (image(4, 4, (1, 1), 0.5), image(4, 4, (1, 2), 0.5), image(4, 4, (1, 1), 0.25));
        assert_ne!(key_of(&a, 4, 4), key_of(&b, 4, 4));
        assert_ne!(key_of(&a, 4, 4), key_of(&c, 4, 4));
        assert_ne!(key_of(&[0.0; 48], 4, 4), key_of(&[0.0; 48], 2, 8));
        let mut cache = NodeFeatureCache::default();
        let l = cache.lookup(&[&a, &b], 4, 4);
        assert!(l.found.iter().all(Option::is_none));
        cache.store(l, [(0, vec![1.0]), (1, vec![2.0])]);
        let l = cache.lookup(&[&b, &c], 4, 4);
        assert_eq!(l.found[0], Some(vec![2.0]));
        assert_eq!(l.found[1], None);
        cache.store(l, [(1, vec![3.0])]);
        assert_eq!(cache.len(), 3); // a was used in the call before
        let l = cache.lookup(&[&c], 4, 4);
        assert_eq!(l.found, vec![Some(vec![3.0])]);
        cache.store(l, []);
        // a was last used two calls ago: gone; b (previous call) and c stay
        assert_eq!(cache.len(), 2);
        let l = cache.lookup(&[&a], 4, 4);
        assert_eq!(l.found, vec![None]);
        cache.store(l, [(0, vec![1.0])]);
        // copies of one image within a call are computed once
        let l = cache.lookup(&[&b, &a, &b, &c, &b], 4, 4);
        assert_eq!(l.same_as, vec![None, None, Some(0), None, Some(0)]);
        assert_eq!(l.found.iter().filter(|f| f.is_some()).count(), 2); // a and c
                                                                       // b is missed once (computed), its two copies count as hits
        assert_eq!(cache.stats(), (2 + 4, 4 + 1));
    }
}
