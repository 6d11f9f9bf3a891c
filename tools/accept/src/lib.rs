//! Closed-loop acceptance: a model run on the simulated UR5e in one process, in lockstep, through
//! the controller isochrond runs, and scored as the paper's experiments score it. The trainer's
//! verdict runs [`acceptance::accept`] at the end of every training of a tool-position model;
//! `isochron-experiments` runs its scenarios on [`lockstep`].

pub mod acceptance;
pub mod lockstep;
