//! Multiply–accumulate counts of behaviour learning's networks, and the sizes at which the
//! two-core and reuse paths switch on.

use crate::world_model::WorldModel;

/// Multiply–accumulates of an [`crate::nn::layers::Mlp`] (`layers` hidden layers of `units`) for
/// one row of `inp` features to `out` outputs.
pub(crate) fn mlp_macs(inp: i64, units: i64, layers: i64, out: i64) -> i64 {
    inp * units + (layers - 1).max(0) * units * units + units * out
}

/// Multiply–accumulates of one prior step ([`crate::world_model::rssm::Rssm::prior_step`]) for one row:
/// the input layer on [z ; a], the GRU on [u ; h], the prior's hidden layer and its logits.
pub(crate) fn prior_step_macs(wm: &WorldModel) -> i64 {
    let r = wm.config().rssm;
    let (st, d, hd) = (r.stoch_dim(), r.deter, r.hidden);
    let a = wm.action_space().dim();
    (st + a) * hd + (hd + d) * 3 * d + d * hd + hd * st
}

/// The first part's rows in [`crate::behavior::ActorCritic::row_halves`] are a multiple of this: ATen's
/// element-wise loops run whole vectors of 16 floats (two AVX2 registers; 32 would be two of
/// AVX-512's) and the rest of a contiguous tensor with the scalar function, whose transcendental
/// results (exp, tanh, the Gaussian noise's log and cos) can differ from the vector one's in the
/// last bit. A first part of whole vectors leaves every element on the side it is on in the
/// whole batch (the second part ends where the batch does).
pub(crate) const ROW_ALIGN: i64 = 32;

/// Imagination runs its rows in two parts, one per core, up to this many multiply–accumulates a
/// step (see [`crate::behavior::ActorCritic::row_halves`]): each part pays the whole per-op overhead on its own
/// core, which pays only while the products are too small to split over both cores themselves
/// (`docs/speed.md` has the measurements).
pub(crate) const ROW_HALVES_MAX_MACS: i64 = 32_000_000;

/// From this many multiply–accumulates per imagination step on, REINFORCE's imagination trains
/// the acting forward instead of running a second one (see
/// [`crate::behavior::ActorCritic::trains_the_acting_forward`]).
pub(crate) const REUSE_MIN_MACS: i64 = 16_000_000;
