//! Soft Actor-Critic and the RLIHF rollout.
//!
//! - [`sac`]: SAC as stable-baselines3 implements it (tanh-squashed Gaussian actor, twin Q
//!   networks with Polyak targets, automatic entropy tuning, PyTorch's Adam and init), with
//!   its checkpoint (one safetensors file, SB3's tensor names) and determinism contract.
//! - [`mlp`], [`policy`]: the hand-written forward and backward passes under it, over flat
//!   f32 parameters that live in candle tensors and are updated in place by candle custom
//!   ops (fused Adam, Polyak). Matrix products run on an AVX-512 kernel of this crate where
//!   the CPU has one (the `gemm` crate otherwise), with the bias + ReLU and the ReLU mask
//!   applied while the tile is in registers.
//! - [`pendulum`]: gymnasium's Pendulum-v1 and the training loop of the learning check.
//! - [`bench`](mod@bench): training throughput on Pendulum and on the robot's lift-place task.
//! - [`rollout`]: one SAC run in the robot environment with the RLIHF reward drawn from a
//!   decoder's feedback bank ([`feedback`]), logged to MCAP ([`log`]), checkpointed so a
//!   killed run continues ([`resume`]).
//!
//! # Why by hand
//!
//! One update at SB3's default size ([256, 256], batch 256) is ~0.5 GFLOP in ~20 products of
//! a few hundred rows; candle's stock ops allocate per op and per gradient and compute
//! gradients nobody needs, which made a candle MLP 2-3x slower than PyTorch here, and the
//! `gemm` crate's stable AVX2 kernels reach ~33 GFLOP/s on these shapes. Written out, the
//! update computes exactly the gradients SAC uses (no input gradient of data, no critic
//! parameter gradient in the actor loss, each row's action gradient through the one critic
//! that gives its minimum) on ~100 GFLOP/s products into buffers allocated once.

pub mod bench;
mod checkpoint;
pub mod config;
mod error;
pub mod feedback;
mod kernels;
pub mod log;
pub mod mlp;
mod params;
pub mod pendulum;
pub mod policy;
mod replay;
pub mod resume;
pub mod rollout;
pub mod sac;

pub use bench::{SacBench, bench_training};
pub use config::SacConfig;
pub use error::AgentError;
pub use pendulum::{Pendulum, train_pendulum};
pub use sac::{Sac, UpdateStats};
