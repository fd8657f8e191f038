//! Buffer placement, offline: every tensor chunk of a [`Plan`] gets a buffer ("arena") and an offset
//! in it, from the chunks' lifetimes. Plain data, made and tested without a device.
//!
//! Each chunk (one binding: a contiguous channel-block range of a tensor, at most the binding limit)
//! lives from the step that first writes it to the last step that reads it. Chunks are placed largest
//! first, each at the lowest aligned offset of an arena where no chunk of an overlapping lifetime
//! lies (first fit in a 1-D address space per arena), so memory is shared across time and the total
//! comes close to the live peak ([`live_peak`]). An arena stays within the device's buffer size.
//! Two tensors that one step reads and writes never share an arena: wgpu forbids a buffer bound
//! read-only and read-write in one dispatch ([`Plan::conflicts`]).

use std::collections::HashSet;

use crate::gpu::network::plan::{Budget, Plan};
use crate::error::{Error, Result};
use crate::model::TensorId;

/// The device limits placement works within.
#[derive(Clone, Copy, Debug)]
pub struct Limits {
    /// Largest buffer (`max_buffer_size`).
    pub max_buffer: u64,
    /// Binding offsets are multiples of this (`min_storage_buffer_offset_alignment`).
    pub alignment: u64,
}

impl Limits {
    /// The limits of a wgpu device.
    pub fn of(limits: &wgpu::Limits) -> Limits {
        Limits {
            max_buffer: limits.max_buffer_size,
            alignment: u64::from(limits.min_storage_buffer_offset_alignment).max(16),
        }
    }
}

/// One chunk to place: channels `c0 .. c0 + count` of `tensor`, alive over steps `start ..= end`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Request {
    /// The tensor.
    pub tensor: TensorId,
    /// First channel held.
    pub c0: usize,
    /// Channels held.
    pub count: usize,
    /// Bytes of the binding.
    pub bytes: u64,
    /// First step alive.
    pub start: usize,
    /// Last step alive (`usize::MAX`: to the end).
    pub end: usize,
}

impl Request {
    fn overlaps(&self, o: &Request) -> bool {
        self.start <= o.end && o.start <= self.end
    }
}

/// Where one chunk lies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PlacedChunk {
    /// First channel held.
    pub c0: usize,
    /// Channels held.
    pub count: usize,
    /// Index into [`Placement::arenas`].
    pub arena: usize,
    /// Byte offset in the arena (a multiple of [`Limits::alignment`]).
    pub offset: u64,
    /// Bytes of the binding.
    pub bytes: u64,
}

/// Every chunk's arena and offset.
#[derive(Clone, Debug, Default)]
pub struct Placement {
    /// Bytes of each arena (one buffer each).
    pub arenas: Vec<u64>,
    /// Per tensor, its chunks by first channel (empty for tensors the plan never writes).
    pub chunks: Vec<Vec<PlacedChunk>>,
}

/// The chunks of every tensor `plan` writes, with their lifetimes; `pinned` tensors live to the end.
pub fn requests(plan: &Plan, budget: &Budget, pinned: &[TensorId]) -> Result<Vec<Request>> {
    let mut out = vec![];
    for (t, life) in plan.lifetimes(pinned).into_iter().enumerate() {
        let Some((start, end)) = life else { continue };
        let p = plan.tensors[t];
        let per = plan.chunk_channels(t, budget)?;
        for c0 in (0..p.channels).step_by(per) {
            let count = per.min(p.channels - c0);
            let bytes = ((count.div_ceil(4) * p.h * p.w) as u64 * budget.element_bytes).max(16);
            out.push(Request {
                tensor: t,
                c0,
                count,
                bytes,
                start,
                end,
            });
        }
    }
    Ok(out)
}

/// The most bytes alive at once (the lower bound of any placement).
pub fn live_peak(requests: &[Request]) -> u64 {
    let steps: HashSet<usize> = requests.iter().map(|r| r.start).collect();
    steps
        .into_iter()
        .map(|s| {
            requests
                .iter()
                .filter(|r| r.start <= s && s <= r.end)
                .map(|r| r.bytes)
                .sum()
        })
        .max()
        .unwrap_or(0)
}

/// An arena being filled.
#[derive(Default)]
struct Arena {
    size: u64,
    tensors: HashSet<TensorId>,
    /// `(request, offset, aligned size)`.
    placed: Vec<(Request, u64, u64)>,
}

impl Arena {
    /// The lowest aligned offset where `r` (of `size` bytes) overlaps no chunk alive with it.
    fn first_fit(&self, r: &Request, size: u64) -> u64 {
        let mut taken: Vec<(u64, u64)> = self
            .placed
            .iter()
            .filter(|(o, _, _)| o.overlaps(r))
            .map(|&(_, off, sz)| (off, off + sz))
            .collect();
        taken.sort_unstable();
        let mut at = 0;
        for (lo, hi) in taken {
            if at + size <= lo {
                break;
            }
            at = at.max(hi);
        }
        at
    }
}

/// Offset packing: each chunk (largest first) at the lowest free offset of the arena that grows
/// least, among the arenas holding no tensor it conflicts with.
fn pack_offsets(
    order: &[&Request],
    conflict: &HashSet<(TensorId, TensorId)>,
    limits: Limits,
) -> Vec<Arena> {
    let mut arenas: Vec<Arena> = vec![];
    for &r in order {
        let size = r.bytes.next_multiple_of(limits.alignment);
        // The arena that grows least (the largest on ties, which keeps the small ones for the
        // chunks that conflict with it); a new one if none can take the chunk.
        let best = arenas
            .iter()
            .enumerate()
            .filter(|(_, a)| !a.tensors.iter().any(|&t| conflict.contains(&(t, r.tensor))))
            .map(|(i, a)| (i, a.first_fit(r, size)))
            .filter(|&(_, off)| off + size <= limits.max_buffer)
            .min_by_key(|&(i, off)| {
                let a = &arenas[i];
                (
                    (off + size).saturating_sub(a.size),
                    std::cmp::Reverse(a.size),
                    i,
                )
            });
        let (i, offset) = best.unwrap_or_else(|| {
            arenas.push(Arena::default());
            (arenas.len() - 1, 0)
        });
        let a = &mut arenas[i];
        a.size = a.size.max(offset + size);
        a.tensors.insert(r.tensor);
        a.placed.push((*r, offset, size));
    }
    arenas
}

/// Whole-buffer reuse: each chunk (largest first) alone at offset 0 of the first buffer whose
/// chunks all live at other times (so no two chunks of a buffer are ever bound together).
fn reuse_whole(order: &[&Request], limits: Limits) -> Vec<Arena> {
    let mut arenas: Vec<Arena> = vec![];
    for &r in order {
        let size = r.bytes.next_multiple_of(limits.alignment);
        let free = arenas
            .iter()
            .position(|a| a.size >= size && a.placed.iter().all(|(o, _, _)| !o.overlaps(r)));
        let i = free.unwrap_or_else(|| {
            arenas.push(Arena::default());
            arenas.len() - 1
        });
        let a = &mut arenas[i];
        a.size = a.size.max(size);
        a.tensors.insert(r.tensor);
        a.placed.push((*r, 0, size));
    }
    arenas
}

impl Placement {
    /// Places every chunk of `plan` (see the module documentation).
    pub fn for_plan(
        plan: &Plan,
        budget: &Budget,
        pinned: &[TensorId],
        limits: Limits,
    ) -> Result<Placement> {
        let reqs = requests(plan, budget, pinned)?;
        Self::pack(&reqs, &plan.conflicts(), plan.tensors.len(), limits)
    }

    /// Places `requests` of `n_tensors` tensors; no arena holds both tensors of a `conflicts` pair.
    pub fn pack(
        requests: &[Request],
        conflicts: &[(TensorId, TensorId)],
        n_tensors: usize,
        limits: Limits,
    ) -> Result<Placement> {
        let conflict: HashSet<(TensorId, TensorId)> = conflicts
            .iter()
            .flat_map(|&(a, b)| [(a, b), (b, a)])
            .collect();
        let mut order: Vec<&Request> = requests.iter().collect();
        order.sort_by(|a, b| b.bytes.cmp(&a.bytes).then(a.start.cmp(&b.start)));
        for r in &order {
            let size = r.bytes.next_multiple_of(limits.alignment);
            if size > limits.max_buffer {
                return Err(Error::Limit {
                    what: format!("a chunk of tensor {}", r.tensor),
                    limit: format!("{} bytes (the device's buffer size)", limits.max_buffer),
                    found: format!("{size} bytes"),
                });
            }
        }
        // Offset packing, unless reusing whole buffers (each holding one chunk at a time) needs
        // less (small images, where conflicts cost more than packing saves).
        let packed = pack_offsets(&order, &conflict, limits);
        let whole = reuse_whole(&order, limits);
        let total = |a: &[Arena]| a.iter().map(|a| a.size).sum::<u64>();
        let arenas = if total(&whole) < total(&packed) {
            whole
        } else {
            packed
        };
        let mut chunks = vec![vec![]; n_tensors];
        for (i, a) in arenas.iter().enumerate() {
            for &(r, offset, _) in &a.placed {
                chunks[r.tensor].push(PlacedChunk {
                    c0: r.c0,
                    count: r.count,
                    arena: i,
                    offset,
                    bytes: r.bytes,
                });
            }
        }
        for c in &mut chunks {
            c.sort_by_key(|c: &PlacedChunk| c.c0);
        }
        Ok(Placement {
            arenas: arenas.iter().map(|a| a.size).collect(),
            chunks,
        })
    }

    /// Bytes of all arenas.
    pub fn total_bytes(&self) -> u64 {
        self.arenas.iter().sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gpu::network::plan::Chunking;
    use crate::model::random::Topology;
    use crate::model::Model;

    const LIMITS: Limits = Limits {
        max_buffer: 1 << 30,
        alignment: 256,
    };

    fn req(tensor: TensorId, bytes: u64, start: usize, end: usize) -> Request {
        Request {
            tensor,
            c0: 0,
            count: 4,
            bytes,
            start,
            end,
        }
    }

    /// No two chunks of one arena that are alive together overlap in bytes; offsets are aligned.
    fn assert_disjoint(reqs: &[Request], p: &Placement, limits: Limits) {
        let placed: Vec<(Request, PlacedChunk)> = reqs
            .iter()
            .map(|r| {
                let c = p.chunks[r.tensor].iter().find(|c| c.c0 == r.c0).unwrap();
                (*r, *c)
            })
            .collect();
        for (i, (ra, a)) in placed.iter().enumerate() {
            assert_eq!(a.offset % limits.alignment, 0);
            assert!(a.offset + a.bytes <= p.arenas[a.arena]);
            assert!(p.arenas[a.arena] <= limits.max_buffer);
            for (rb, b) in &placed[i + 1..] {
                if a.arena == b.arena && ra.overlaps(rb) {
                    assert!(
                        a.offset + a.bytes <= b.offset || b.offset + b.bytes <= a.offset,
                        "{ra:?} and {rb:?} overlap"
                    );
                }
            }
        }
    }

    #[test]
    fn disjoint_lifetimes_share_bytes_and_overlapping_ones_do_not() {
        let reqs = [req(0, 1000, 0, 1), req(1, 1000, 1, 2), req(2, 1000, 2, 3)];
        let p = Placement::pack(&reqs, &[], 3, LIMITS).unwrap();
        assert_disjoint(&reqs, &p, LIMITS);
        // 0 and 2 never live together: one arena of two aligned slots.
        assert_eq!(p.arenas, vec![2048]);
        assert_eq!(p.chunks[0][0].offset, p.chunks[2][0].offset);
        assert_eq!(live_peak(&reqs), 2000);
    }

    #[test]
    fn smaller_chunks_fill_the_gaps_of_larger_ones() {
        // A big tensor early, two halves of its size later at once: they sit in its bytes.
        let reqs = [req(0, 4096, 0, 1), req(1, 2048, 2, 3), req(2, 2048, 2, 3)];
        let p = Placement::pack(&reqs, &[], 3, LIMITS).unwrap();
        assert_disjoint(&reqs, &p, LIMITS);
        assert_eq!(p.total_bytes(), 4096);
    }

    #[test]
    fn conflicting_tensors_get_separate_arenas() {
        let reqs = [req(0, 1000, 0, 1), req(1, 1000, 1, 2)];
        let p = Placement::pack(&reqs, &[(0, 1)], 2, LIMITS).unwrap();
        assert_eq!(p.arenas.len(), 2);
        assert_ne!(p.chunks[0][0].arena, p.chunks[1][0].arena);
    }

    #[test]
    fn arenas_stay_within_the_buffer_size() {
        let limits = Limits {
            max_buffer: 4096,
            alignment: 256,
        };
        let reqs: Vec<Request> = (0..5).map(|t| req(t, 2000, 0, 9)).collect();
        let p = Placement::pack(&reqs, &[], 5, limits).unwrap();
        assert_disjoint(&reqs, &p, limits);
        assert_eq!(p.arenas, vec![4096, 4096, 2048]);
        let too_big = [req(0, 5000, 0, 1)];
        assert!(matches!(
            Placement::pack(&too_big, &[], 1, limits),
            Err(Error::Limit { .. })
        ));
    }

    #[test]
    fn the_network_places_near_its_live_peak_with_chunks_within_the_binding_limit() {
        let net = Model::random(&Topology::released(), 1).unwrap().net;
        for element_bytes in [16, 8] {
            let budget = Budget {
                element_bytes,
                max_binding: 128 << 20,
                device_max: 128 << 20,
            };
            let plan = Plan::lower(&net, 64, 2048, budget).unwrap();
            let reqs = requests(&plan, &budget, &[plan.logits]).unwrap();
            assert!(reqs.iter().all(|r| r.bytes <= budget.max_binding));
            let limits = Limits {
                max_buffer: 2 << 30,
                alignment: 256,
            };
            let p = Placement::pack(&reqs, &plan.conflicts(), plan.tensors.len(), limits).unwrap();
            assert_disjoint(&reqs, &p, limits);
            let (total, peak) = (p.total_bytes(), live_peak(&reqs));
            eprintln!(
                "{element_bytes} B/element: placed {} MiB in {} arenas, live peak {} MiB",
                total >> 20,
                p.arenas.len(),
                peak >> 20
            );
            assert!(total >= peak);
            assert!(
                total * 100 <= peak * 115,
                "placed {total} vs live peak {peak}"
            );
        }
    }

    #[test]
    fn never_more_than_reusing_whole_buffers() {
        let net = Model::random(&Topology::released(), 1).unwrap().net;
        let budget = Budget {
            element_bytes: 16,
            max_binding: 128 << 20,
            device_max: 128 << 20,
        };
        let plan = Plan::lower(&net, 64, 256, budget).unwrap();
        let reqs = requests(&plan, &budget, &[plan.logits]).unwrap();
        let p = Placement::pack(&reqs, &plan.conflicts(), plan.tensors.len(), LIMITS).unwrap();
        assert_disjoint(&reqs, &p, LIMITS);
        let mut order: Vec<&Request> = reqs.iter().collect();
        order.sort_by(|a, b| b.bytes.cmp(&a.bytes).then(a.start.cmp(&b.start)));
        let whole: u64 = reuse_whole(&order, LIMITS).iter().map(|a| a.size).sum();
        assert!(p.total_bytes() <= whole);
    }

    #[test]
    fn a_small_binding_budget_chunks_tensors() {
        let net = Model::random(&Topology::narrow(8), 5).unwrap().net;
        let budget = Budget {
            element_bytes: 16,
            max_binding: 32 << 10,
            device_max: 1 << 20,
        };
        let plan = Plan::lower(&net, 16, 64, budget).unwrap();
        let reqs = requests(&plan, &budget, &[plan.logits]).unwrap();
        for r in &reqs {
            // Binding-chunked tensors fit the budget; the others (input, logits, head bands and
            // partials, which share the band's chunking) fit the device.
            let limit = match plan.tensors[r.tensor].chunking {
                Chunking::Binding => budget.max_binding,
                _ => budget.device_max,
            };
            assert!(r.bytes <= limit, "{r:?}");
        }
        assert!(reqs.iter().any(|r| r.c0 > 0), "something is chunked");
        let p = Placement::pack(&reqs, &plan.conflicts(), plan.tensors.len(), LIMITS).unwrap();
        assert_disjoint(&reqs, &p, LIMITS);
        // Chunks of one tensor cover its channels in order.
        for (t, cs) in p.chunks.iter().enumerate() {
            let mut c0 = 0;
            for c in cs {
                assert_eq!(c.c0, c0);
                c0 += c.count;
            }
            assert!(cs.is_empty() || c0 == plan.tensors[t].channels);
        }
    }
}
