//! criterion benchmarks of equi, one file per workload in `benches/`:
//!
//! - `kernel_basis`: building the steerable bases of the paper's C8 encoder;
//! - `action`: relative and delta encoding of a training batch of action windows;
//! - `encoder`: the paper's C8 encoder at 76x76 (training step at batch 64, batch-1 inference,
//!   equivariant modules and exported form);
//! - `frame_averaging`: Frame Averaging of a ResNet-18 trunk;
//! - `unet_sampling`: DDPM / DDIM chunks of the ConditionalUnet1d policy head;
//! - `simulator`: the built-in simulator and its cameras;
//! - `policy_train_step`: one training step of the CPU preset's policy.
//!
//! `cargo bench --bench encoder` runs one of them; the library itself is empty.
