use super::*;

#[test]
fn blend_skin_merges_by_joint_and_keeps_four() {
    let (j, w) = blend_skin(
        [0, 1, 2, 3],
        [0.4, 0.3, 0.2, 0.1],
        [1, 4, 5, 0],
        [0.7, 0.1, 0.1, 0.1],
        0.5,
    );
    // Joint 1: 0.15 + 0.35 = 0.5, joint 0: 0.2 + 0.05 = 0.25, joint 2: 0.1, then 3/4/5 at
    // 0.05 each: joint 3 wins the tie.
    assert_eq!(j, [1, 0, 2, 3]);
    let total = 0.5 + 0.25 + 0.1 + 0.05;
    assert!((w[0] - 0.5 / total).abs() < 1e-6, "{w:?}");
    assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-6);
}

#[test]
fn heap_pops_cheapest_then_lowest_index() {
    let e = |cost, a, b| Entry::new(cost, a, b, 0);
    let mut h = Heap4::from_vec(vec![e(1.0, 0, 1), e(0.5, 3, 4), e(0.5, 2, 9), e(0.5, 2, 7)]);
    let order: Vec<(u32, u32)> = std::iter::from_fn(|| h.pop().map(|x| (x.a(), x.b()))).collect();
    assert_eq!(order, [(2, 7), (2, 9), (3, 4), (0, 1)]);
}

#[test]
fn merge_keeps_the_descending_order() {
    let e = |c: f64, a: u32| Entry::new(c, a, a + 1, 0);
    let x = vec![e(0.1, 1), e(0.5, 2), e(2.0, 3)];
    let y = vec![e(0.2, 4), e(0.5, 1), e(9.0, 5)];
    let mut both = [x.clone(), y.clone()].concat();
    both.sort_unstable_by(|p, q| q.cmp(p));
    // Into a buffer that already holds something: it is cleared.
    let mut out = vec![e(5.0, 9)];
    merge_descending(&x, &y, &mut out);
    assert_eq!(out, both);
    merge_descending(&[], &y, &mut out);
    assert_eq!(out, y);
    assert!((both[0].cost() - 0.1).abs() < 1e-7, "{}", both[0].cost());
}

#[test]
fn heap4_pops_like_the_binary_heap() {
    use std::collections::BinaryHeap;
    // A fixed pseudo-random stream of pushes and pops, repeats included.
    let mut x = 12345u64;
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    let start: Vec<Entry> = (0..1000)
        .map(|_| {
            let r = next();
            Entry::new(
                (r % 97) as f64,
                (r >> 8) as u32 % 50,
                (r >> 20) as u32 % 50,
                0,
            )
        })
        .collect();
    let mut ours = Heap4::from_vec(start.clone());
    let mut std_heap = BinaryHeap::from(start);
    for step in 0..5000 {
        let r = next();
        if r % 3 == 0 {
            assert_eq!(ours.pop(), std_heap.pop(), "pop {step}");
        } else {
            let e = Entry::new(
                (r % 89) as f64,
                (r >> 9) as u32 % 60,
                (r >> 21) as u32 % 60,
                1,
            );
            ours.push(e);
            std_heap.push(e);
        }
        assert_eq!(ours.peek(), std_heap.peek());
        assert_eq!(ours.len(), std_heap.len());
    }
    while let Some(e) = std_heap.pop() {
        assert_eq!(ours.pop(), Some(e));
    }
    assert_eq!(ours.pop(), None);
}

#[test]
fn replay_blends_in_collapse_order() {
    let mut attrs = Attributes {
        colors: Some(vec![[0.0; 3], [1.0; 3], [0.5; 3]]),
        uvs: Some(vec![[0.0, 0.0], [1.0, 1.0], [0.0, 1.0]]),
        ..Attributes::default()
    };
    // 1 into 0 halfway, then 2 into 0 a quarter of the way.
    let merge = |kept, removed, t| Merge { kept, removed, t };
    replay(&[merge(0, 1, 0.5), merge(0, 2, 0.25)], &mut attrs);
    let c = attrs.colors.unwrap()[0];
    assert!((c[0] - 0.5).abs() < 1e-6, "{c:?}");
    let uv = attrs.uvs.unwrap()[0];
    assert!(
        (uv[0] - 0.375).abs() < 1e-6 && (uv[1] - 0.625).abs() < 1e-6,
        "{uv:?}"
    );
}
