//! The two ways `nn` computes a network agree: `Mlp` (packed weights, AVX-512 kernels with
//! fused epilogues, where the CPU has them) and the layers' public methods composed by hand
//! (the `gemm` crate, which is also `Mlp`'s path on other CPUs).
//!
//! Forward outputs, parameter gradients and input gradients are compared for every
//! activation and for shapes with narrow (< 16) and wide dimensions, panel remainders and
//! row tails; and the weights stay in step with the parameters after every kind of change.

use dojo::nn::{Activation, Dense, Init, Mlp, MlpCache};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// Rounding differs between the paths (order of the sums), nothing else.
fn assert_close(what: &str, got: &[f32], want: &[f32]) {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= 2e-4 * (1.0 + w.abs()),
            "{what}[{i}]: {g} vs {w}"
        );
    }
}

/// Forward, parameter gradients and input gradient of `mlp` through its layers' public
/// methods (the portable path).
fn by_layers(mlp: &Mlp, x: &[f32], d_out: &[f32], batch: usize) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let layers: Vec<Dense> = mlp.layers().to_vec();
    let mut acts = vec![x.to_vec()];
    for (l, layer) in layers.iter().enumerate() {
        let mut y = vec![0.0; batch * layer.out_features];
        layer.forward(
            &mlp.params()[mlp.layer_range(l)],
            &acts[l],
            &mut y,
            batch,
            1,
        );
        acts.push(y);
    }
    let mut grads = vec![0.0; mlp.num_params()];
    let mut d_y = d_out.to_vec();
    for (l, layer) in layers.iter().enumerate().rev() {
        let mut d_pre = vec![0.0; batch * layer.out_features];
        layer.backward_activation(&acts[l + 1], &d_y, &mut d_pre, batch);
        let range = mlp.layer_range(l);
        layer.accumulate_param_grads(&mut grads[range.clone()], &acts[l], &d_pre, batch, 1);
        let mut d_x = vec![0.0; batch * layer.in_features];
        layer.input_grad(&mlp.params()[range], &d_pre, &mut d_x, batch, 1);
        d_y = d_x;
    }
    (acts.pop().unwrap_or_default(), grads, d_y)
}

fn network(sizes: &[usize], hidden: Activation, rng: &mut Pcg64Mcg) -> Mlp {
    Mlp::new(sizes, hidden, Activation::Tanh, Init::TorchDefault, rng).unwrap()
}

#[test]
fn packed_kernels_and_portable_path_agree() {
    let mut rng = Pcg64Mcg::seed_from_u64(3);
    let shapes: [&[usize]; 5] = [
        &[3, 256, 256, 2],
        &[4, 64, 64, 1],
        &[17, 48, 300, 5],
        &[2, 16, 15, 16],
        &[40, 33, 1],
    ];
    for sizes in shapes {
        for hidden in [Activation::Relu, Activation::Tanh, Activation::Identity] {
            for batch in [1, 13, 64] {
                let mut mlp = network(sizes, hidden, &mut rng);
                let n_out = mlp.out_features();
                let x: Vec<f32> = (0..batch * sizes[0])
                    .map(|_| rng.random_range(-1.0..1.0))
                    .collect();
                let d_out: Vec<f32> = (0..batch * n_out)
                    .map(|_| rng.random_range(-1.0..1.0))
                    .collect();
                let (want_y, want_g, want_dx) = by_layers(&mlp, &x, &d_out, batch);
                let what = format!("{sizes:?} {hidden:?} batch {batch}");

                let mut cache = MlpCache::new(&mlp, 64);
                let y = mlp.forward(&mut cache, &x, batch).to_vec();
                assert_close(&format!("{what} output"), &y, &want_y);
                mlp.grads_mut().fill(7.0);
                mlp.backward_fresh(&mut cache, &d_out);
                assert_close(&format!("{what} fresh grads"), mlp.grads(), &want_g);
                mlp.zero_grad();
                let d_x = mlp.backward_with_input_grad(&mut cache, &d_out).to_vec();
                assert_close(&format!("{what} grads"), mlp.grads(), &want_g);
                assert_close(&format!("{what} input grad"), &d_x, &want_dx);
                let d_x = mlp.input_grad(&mut cache, &d_out).to_vec();
                assert_close(&format!("{what} input grad only"), &d_x, &want_dx);

                // A forward-only copy computes the same, backward included (portable path).
                let mut target = mlp.clone().forward_only();
                let mut cache = MlpCache::new(&target, 64);
                let y = target.forward(&mut cache, &x, batch).to_vec();
                assert_close(&format!("{what} forward-only output"), &y, &want_y);
                let d_x = target.backward_with_input_grad(&mut cache, &d_out).to_vec();
                assert_close(&format!("{what} forward-only input grad"), &d_x, &want_dx);
            }
        }
    }
}

#[test]
fn weights_follow_every_change_of_the_parameters() {
    let mut rng = Pcg64Mcg::seed_from_u64(4);
    let sizes = [4, 64, 40, 1];
    let x: Vec<f32> = (0..8 * 4).map(|_| rng.random_range(-1.0..1.0)).collect();
    let mut a = network(&sizes, Activation::Relu, &mut rng);
    let b = network(&sizes, Activation::Relu, &mut rng);
    let forward = |m: &Mlp| m.forward(&mut MlpCache::new(m, 8), &x, 8).to_vec();
    let d_out = vec![0.0; 8];
    // Each change must show in the next forward pass exactly as the portable path sees it.
    let agree = |m: &Mlp, what: &str| {
        let (want, _, _) = by_layers(m, &x, &d_out, 8);
        assert_close(what, &forward(m), &want);
    };
    a.params_mut()[5] += 0.5;
    agree(&a, "after params_mut");
    a.soft_update_from(&b, 0.3).unwrap();
    agree(&a, "after soft_update_from");
    a.copy_params_from(&b).unwrap();
    assert_eq!(forward(&a), forward(&b), "after copy_params_from");
    {
        let (mut p, _) = a.params_and_grads_mut();
        p.iter_mut().for_each(|v| *v *= -0.5);
    }
    agree(&a, "after params_and_grads_mut");
    let mut t = a.clone().forward_only();
    t.soft_update_from(&b, 0.5).unwrap();
    agree(&t, "forward-only after soft_update_from");
}

#[test]
fn retained_rows_get_exactly_their_full_batch_input_gradient() {
    let mut rng = Pcg64Mcg::seed_from_u64(5);
    for sizes in [&[4usize, 256, 256, 1][..], &[5, 40, 17, 3]] {
        let mlp = network(sizes, Activation::Relu, &mut rng);
        let batch = 61;
        let n_in = sizes[0];
        let x: Vec<f32> = (0..batch * n_in)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let d_out: Vec<f32> = (0..batch * mlp.out_features())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let mut cache = MlpCache::new(&mlp, batch);
        mlp.forward(&mut cache, &x, batch);
        let full = mlp.input_grad(&mut cache, &d_out).to_vec();

        // Rows that straddle the kernels' 14-row tiles, the first and the last included.
        let rows: Vec<usize> = (0..batch).filter(|i| i % 3 != 1 || *i == 13).collect();
        let n_out = mlp.out_features();
        let kept_d_out: Vec<f32> = rows
            .iter()
            .flat_map(|&i| d_out[i * n_out..(i + 1) * n_out].iter().copied())
            .collect();
        cache.retain_rows(&rows);
        assert_eq!(cache.batch(), rows.len());
        let kept = mlp.input_grad(&mut cache, &kept_d_out);
        for (j, &i) in rows.iter().enumerate() {
            assert_eq!(
                kept[j * n_in..(j + 1) * n_in],
                full[i * n_in..(i + 1) * n_in],
                "{sizes:?}: row {i}"
            );
        }
    }
}

#[test]
#[should_panic(expected = "ascending rows")]
fn retain_rows_rejects_rows_out_of_order() {
    let mut rng = Pcg64Mcg::seed_from_u64(6);
    let mlp = network(&[2, 8, 1], Activation::Relu, &mut rng);
    let mut cache = MlpCache::new(&mlp, 4);
    mlp.forward(&mut cache, &[0.0; 8], 4);
    cache.retain_rows(&[2, 1]);
}
