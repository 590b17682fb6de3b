//! `seed_for_step` reseeds libtorch's global generator reproducibly: the
//! same (seed, step) gives the same draws. Alone in this test binary, since
//! the generator is process-wide and parallel tests would draw in between.

use bkd_distill::state::seed_for_step;
use tch::{Device, Kind, Tensor};

#[test]
fn same_seed_same_draws() {
    tch::manual_seed(seed_for_step(1, 3));
    let x = Tensor::randn([4], (Kind::Float, Device::Cpu));
    let d = Tensor::rand([8], (Kind::Float, Device::Cpu)).dropout(0.5, true);
    tch::manual_seed(seed_for_step(1, 3));
    assert!(x.equal(&Tensor::randn([4], (Kind::Float, Device::Cpu))));
    assert!(d.equal(&Tensor::rand([8], (Kind::Float, Device::Cpu)).dropout(0.5, true)));
    tch::manual_seed(seed_for_step(1, 4));
    assert!(!x.equal(&Tensor::randn([4], (Kind::Float, Device::Cpu))));
}
