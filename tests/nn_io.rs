//! Serialisation, initialisation and determinism of `dojo::nn`.

use dojo::nn::{self, Activation, Adam, AdamConfig, Init, Mlp, MlpCache, NnError};
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;

fn net(sizes: &[usize], seed: u64) -> Mlp {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    Mlp::new(
        sizes,
        Activation::Relu,
        Activation::Tanh,
        Init::TorchDefault,
        &mut rng,
    )
    .unwrap()
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn safetensors_round_trip_is_bit_identical() {
    let a = net(&[3, 16, 8, 2], 1);
    let mut b = net(&[3, 16, 8, 2], 2);
    assert_ne!(bits(a.params()), bits(b.params()));
    let bytes = a.to_safetensors("actor.").unwrap();
    b.load_safetensors(&bytes, "actor.").unwrap();
    assert_eq!(bits(a.params()), bits(b.params()));

    let dir = std::env::temp_dir().join(format!("dojo-nn-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("net.safetensors");
    a.save_file(&path, "").unwrap();
    let mut c = net(&[3, 16, 8, 2], 3);
    c.load_file(&path, "").unwrap();
    assert_eq!(bits(a.params()), bits(c.params()));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn names_and_shapes_follow_torch_sequential() {
    let a = net(&[3, 4, 2], 1);
    let bytes = a.to_safetensors("q.").unwrap();
    let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut names = file.names();
    names.sort();
    assert_eq!(names, ["q.0.bias", "q.0.weight", "q.2.bias", "q.2.weight"]);
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let module = meta.metadata().as_ref().unwrap().get("q.module").unwrap();
    assert_eq!(
        module,
        "Sequential(Linear(3, 4), ReLU(), Linear(4, 2), Tanh())"
    );
    let w0 = file.tensor("q.0.weight").unwrap();
    assert_eq!(w0.shape(), [4, 3]); // PyTorch's [out, in]
    // weight[o][i] in the file is W[i, o] in memory ([in, out]).
    let (o, i) = (2, 1);
    let start = 4 * (o * 3 + i);
    let d = &w0.data()[start..start + 4];
    let in_file = f32::from_le_bytes([d[0], d[1], d[2], d[3]]);
    assert_eq!(in_file, a.params()[i * 4 + o]);
}

#[test]
fn several_networks_share_one_file() {
    let actor = net(&[3, 8, 1], 1);
    let critic = net(&[4, 8, 1], 2);
    let bytes = nn::safetensors::serialize(&[("actor.", &actor), ("critic.", &critic)]).unwrap();
    let (mut a2, mut c2) = (net(&[3, 8, 1], 5), net(&[4, 8, 1], 6));
    nn::safetensors::deserialize_into(&bytes, &mut [("actor.", &mut a2), ("critic.", &mut c2)])
        .unwrap();
    assert_eq!(bits(actor.params()), bits(a2.params()));
    assert_eq!(bits(critic.params()), bits(c2.params()));
}

#[test]
fn shape_mismatch_is_a_typed_error_and_changes_nothing() {
    let a = net(&[3, 16, 2], 1);
    let mut b = net(&[3, 17, 2], 2);
    let before = bits(b.params());
    let err = b
        .load_safetensors(&a.to_safetensors("").unwrap(), "")
        .unwrap_err();
    match err {
        NnError::ShapeMismatch {
            name,
            expected,
            found,
        } => {
            assert_eq!(name, "0.weight");
            assert_eq!(expected, [17, 3]);
            assert_eq!(found, [16, 3]);
        }
        other => panic!("expected ShapeMismatch, got {other:?}"),
    }
    assert_eq!(before, bits(b.params()));
}

#[test]
fn missing_prefix_and_bad_files_are_errors() {
    let a = net(&[3, 4, 2], 1);
    let bytes = a.to_safetensors("actor.").unwrap();
    let mut b = net(&[3, 4, 2], 2);
    assert!(
        matches!(b.load_safetensors(&bytes, "critic."), Err(NnError::MissingTensor(n)) if n == "critic.0.weight")
    );
    // Every truncation, from an empty buffer to one byte short, is an error, not a panic.
    for len in 0..bytes.len() {
        let result = b.load_safetensors(&bytes[..len], "actor.");
        assert!(
            matches!(result, Err(NnError::SafeTensors(_))),
            "truncated to {len}: {result:?}"
        );
    }
    // Garbage header.
    let mut junk = bytes.clone();
    junk[8..16].copy_from_slice(b"notjson!");
    assert!(b.load_safetensors(&junk, "actor.").is_err());
    let missing = std::env::temp_dir().join("dojo-nn-no-such-file.safetensors");
    assert!(matches!(b.load_file(&missing, ""), Err(NnError::Io { .. })));
}

#[test]
fn wrong_dtype_is_rejected() {
    let data = vec![0u8; 8 * 3 * 4];
    let view =
        safetensors::tensor::TensorView::new(safetensors::Dtype::F64, vec![4, 3], &data).unwrap();
    let bytes = safetensors::serialize([("0.weight", view)], None).unwrap();
    let mut b = net(&[3, 4, 2], 2);
    assert!(matches!(
        b.load_safetensors(&bytes, ""),
        Err(NnError::WrongDtype { .. })
    ));
}

#[test]
fn invalid_arch_is_an_error() {
    let mut rng = Pcg64Mcg::seed_from_u64(0);
    for sizes in [&[][..], &[3][..], &[3, 0, 1][..]] {
        let r = Mlp::new(
            sizes,
            Activation::Relu,
            Activation::Identity,
            Init::TorchDefault,
            &mut rng,
        );
        assert!(matches!(r, Err(NnError::InvalidArch { .. })));
    }
}

#[test]
fn torch_default_init_bounds() {
    let a = net(&[16, 64, 4], 7);
    for (l, layer) in a.layers().iter().enumerate() {
        let bound = 1.0 / (layer.in_features as f32).sqrt();
        let p = &a.params()[a.layer_range(l)];
        assert!(p.iter().all(|v| v.abs() <= bound));
        // Uniform on [-bound, bound]: the largest draw comes close to the bound.
        assert!(p.iter().fold(0.0f32, |m, v| m.max(v.abs())) > 0.9 * bound);
    }
}

#[test]
fn orthogonal_init_is_orthogonal_with_gain() {
    let mut rng = Pcg64Mcg::seed_from_u64(9);
    for &(rows, cols) in &[(8, 8), (16, 5), (5, 16)] {
        let gain = 1.7f32;
        let w = nn::orthogonal(rows, cols, gain, &mut rng);
        // The shorter side's vectors are orthonormal (times gain).
        let short = rows.min(cols);
        for a in 0..short {
            for b in 0..short {
                let dot: f64 = (0..rows.max(cols))
                    .map(|k| {
                        let (x, y) = if rows >= cols {
                            (w[k * cols + a], w[k * cols + b])
                        } else {
                            (w[a * cols + k], w[b * cols + k])
                        };
                        f64::from(x) * f64::from(y)
                    })
                    .sum();
                let want = if a == b { f64::from(gain * gain) } else { 0.0 };
                assert!((dot - want).abs() < 1e-5, "{rows}x{cols} ({a},{b}): {dot}");
            }
        }
    }
    let mut rng = Pcg64Mcg::seed_from_u64(10);
    let pi = Mlp::new(
        &[3, 64, 64, 1],
        Activation::Tanh,
        Activation::Identity,
        Init::sb3_policy(),
        &mut rng,
    )
    .unwrap();
    let last = pi.layers().len() - 1;
    let p = &pi.params()[pi.layer_range(last)];
    let (w, b) = p.split_at(64);
    // A single output row of an orthogonal matrix has norm = gain.
    let norm = w.iter().map(|v| v * v).sum::<f32>().sqrt();
    assert!((norm - 0.01).abs() < 1e-6);
    assert!(b.iter().all(|&v| v == 0.0));
}

/// Same seed, same everything: initial parameters and the parameters after training steps.
#[test]
fn same_seed_is_bit_identical() {
    fn train(seed: u64) -> (Vec<u32>, Vec<u32>) {
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let mut q = Mlp::new(
            &[4, 32, 32, 1],
            Activation::Relu,
            Activation::Identity,
            Init::TorchDefault,
            &mut rng,
        )
        .unwrap();
        let mut pi = Mlp::new(
            &[3, 16, 2],
            Activation::Tanh,
            Activation::Identity,
            Init::sb3_policy(),
            &mut rng,
        )
        .unwrap();
        let init = bits(q.params());
        let mut adam = Adam::new(q.num_params(), AdamConfig::default());
        let mut cache = MlpCache::new(&q, 16);
        let x: Vec<f32> = (0..64).map(|i| (i as f32 * 0.37).sin()).collect();
        for _ in 0..5 {
            q.zero_grad();
            let y = q.forward(&mut cache, &x, 16).to_vec();
            q.backward(&mut cache, &y);
            adam.step_mlp(&mut q);
        }
        let mut all = bits(q.params());
        all.extend(bits(pi.params()));
        pi.zero_grad();
        (init, all)
    }
    assert_eq!(train(42), train(42));
    assert_ne!(train(42).0, train(43).0);
}

#[test]
fn predict_matches_batched_forward() {
    let a = net(&[3, 16, 2], 4);
    let x = [0.1f32, -0.4, 0.9, 0.3, 0.2, -0.7];
    let mut cache = MlpCache::new(&a, 2);
    let batched = a.forward(&mut cache, &x, 2).to_vec();
    assert_eq!(a.predict(&x[3..]), batched[2..]);
    let mut out = [0.0; 2];
    let mut one = MlpCache::new(&a, 1);
    a.forward_one(&mut one, &x[..3], &mut out);
    assert_eq!(out, batched[..2]);
}

#[test]
fn target_updates() {
    let src = net(&[3, 8, 1], 1);
    let mut tgt = net(&[3, 8, 1], 2);
    let before = tgt.params().to_vec();
    tgt.soft_update_from(&src, 0.005).unwrap();
    for ((t, s), b) in tgt.params().iter().zip(src.params()).zip(&before) {
        assert_eq!(*t, b * (1.0 - 0.005) + 0.005 * s);
    }
    tgt.copy_params_from(&src).unwrap();
    assert_eq!(tgt.params(), src.params());
    let mut other = net(&[3, 9, 1], 3);
    assert!(matches!(
        other.soft_update_from(&src, 0.5),
        Err(NnError::ArchMismatch { .. })
    ));
}

/// A PyTorch `Sequential` loaded from the file computes what the `Mlp` computes: evaluate
/// The stored form of `W` is a permutation of row-major `[in, out]` that the conversions undo,
/// and is row-major itself up to 32 outputs.
#[test]
fn weight_layout_is_a_permutation_of_row_major() {
    for (n_in, n_out) in [(3, 1), (5, 32), (4, 33), (7, 70), (2, 256)] {
        let layer = nn::Dense::new(n_in, n_out, Activation::Relu);
        let mut seen = vec![false; n_in * n_out];
        for i in 0..n_in {
            for o in 0..n_out {
                let at = layer.weight_index(i, o);
                assert!(!seen[at], "{n_in}x{n_out}: ({i}, {o}) shares {at}");
                seen[at] = true;
                if n_out <= 32 {
                    assert_eq!(at, i * n_out + o);
                }
            }
        }
        let rows: Vec<f32> = (0..n_in * n_out).map(|k| k as f32).collect();
        let mut stored = vec![0.0; n_in * n_out];
        layer.weights_from_rows(&rows, &mut stored);
        assert_eq!(layer.weights_to_rows(&stored), rows);
    }
}

/// `y = act(x @ weight.T + bias)` layer by layer from the file's tensors alone.
#[test]
fn file_tensors_compute_the_same_function_the_torch_way() {
    // Widths past one 32-column panel, with narrow last panels (70 = 2 x 32 + 6, 40 = 32 + 8),
    // so the stored form differs from row-major and the file must undo it.
    let a = net(&[3, 70, 40, 2], 11);
    let bytes = a.to_safetensors("").unwrap();
    let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let floats = |name: &str| -> (Vec<usize>, Vec<f64>) {
        let t = file.tensor(name).unwrap();
        let v = t
            .data()
            .chunks_exact(4)
            .map(|c| f64::from(f32::from_le_bytes([c[0], c[1], c[2], c[3]])))
            .collect();
        (t.shape().to_vec(), v)
    };
    let x = [0.3f32, -0.8, 0.5];
    let mut h: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
    for l in 0..3 {
        let (shape, w) = floats(&format!("{}.weight", 2 * l));
        let (_, b) = floats(&format!("{}.bias", 2 * l));
        let (n_out, n_in) = (shape[0], shape[1]);
        let mut y: Vec<f64> = (0..n_out)
            .map(|o| b[o] + (0..n_in).map(|i| w[o * n_in + i] * h[i]).sum::<f64>())
            .collect();
        for v in &mut y {
            *v = if l < 2 { v.max(0.0) } else { v.tanh() };
        }
        h = y;
    }
    let ours = a.predict(&x);
    for (o, t) in ours.iter().zip(&h) {
        assert!((f64::from(*o) - t).abs() < 1e-5, "{o} vs {t}");
    }
}

/// Threaded products give the same results as single-threaded ones up to summation order,
/// and the same results run to run.
#[test]
fn threads_change_nothing_but_rounding() {
    let batch = 256;
    let x: Vec<f32> = (0..batch * 4).map(|i| (i as f32 * 0.013).sin()).collect();
    let d: Vec<f32> = (0..batch)
        .map(|i| (i as f32 * 0.07).cos() / batch as f32)
        .collect();
    let run = |threads: usize| {
        let mut q = net(&[4, 256, 256, 1], 5);
        q.set_threads(threads);
        let mut cache = MlpCache::new(&q, batch);
        let y = q.forward(&mut cache, &x, batch).to_vec();
        let dx = q.backward_with_input_grad(&mut cache, &d).to_vec();
        (y, dx, q.grads().to_vec())
    };
    let one = run(1);
    let two = run(2);
    assert_eq!(two, run(2), "threaded results differ run to run");
    for (a, b) in [(&one.0, &two.0), (&one.1, &two.1), (&one.2, &two.2)] {
        for (u, v) in a.iter().zip(b.iter()) {
            assert!((u - v).abs() <= 1e-5 * (1.0 + u.abs()), "{u} vs {v}");
        }
    }
}
