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

/// From this many multiply–accumulates per imagination step on, REINFORCE's imagination trains
/// the acting forward instead of running a second one (see
/// [`crate::behavior::ActorCritic::trains_the_acting_forward`]).
pub(crate) const REUSE_MIN_MACS: i64 = 16_000_000;
