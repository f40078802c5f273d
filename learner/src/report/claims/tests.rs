use super::*;

fn cell(dt: f64, scheme: &str, t: f64, overall: (f64, f64), fin: (f64, f64)) -> CellRow {
    CellRow {
        key: format!("{scheme}-{dt}-{t}"),
        dt,
        scheme: scheme.into(),
        batch_size: 2000,
        batch_time_s: t,
        seeds: 5,
        overall: Est::of_cell(overall.0, overall.1, 5),
        overall_auc: None,
        final_return: Est::of_cell(fin.0, fin.1, 5),
    }
}

#[test]
fn a_faithful_figure_with_a_row_that_did_not_run_faithful_is_refused() {
    let dir = std::env::temp_dir().join(format!("dtppo-report-ran-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let docs = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/figures");
    std::fs::copy(docs.join("fig6-quick-paper-summary.csv"), dir.join("fig6-quick-paper-summary.csv"))
        .expect("copy summary");
    let header = format!(
        "run_id,cell,seed,finished,episodes,overall_average_return,final_return,overall_average_return_auc,{}",
        crate::sweep::aggregate::WHAT_RAN_COLUMNS.join(",")
    );
    let row = |protocol: &str, dynamics: &str| {
        format!(
            "r,c,1,1,10,-3,-2,-3,reacher,2,dt-aware,4000,106,38,0.99,0.95,{protocol},paper,{dynamics},1,1,3000000,3000000,abc,00ff,avx512,fma-sequential-k/v1,true"
        )
    };
    let write = |rows: &[String]| {
        std::fs::write(dir.join("fig6-quick-paper-runs.csv"), format!("{header}\n{}\n", rows.join("\n")))
            .expect("write runs");
    };
    write(&[row("paper", "pybullet"), row("paper", "pybullet")]);
    let f = Figure::load(&dir, "fig6", "quick-paper").expect("loads").expect("present");
    assert_eq!(
        f.ran,
        Ran::Recorded { runs: 2, builds: vec!["abc+00ff".into()], kernels: vec!["fma-sequential-k/v1".into()] }
    );
    write(&[row("paper", "pybullet"), row("exact-batch", "pybullet")]);
    let e = Figure::load(&dir, "fig6", "quick-paper").err().expect("refused").to_string();
    assert!(e.contains("line 3") && e.contains("`protocol` = \"exact-batch\"") && e.contains("\"paper\""), "{e}");
    write(&[row("paper", "geometry")]);
    let e = Figure::load(&dir, "fig6", "quick-paper").err().expect("refused").to_string();
    assert!(e.contains("`dynamics` = \"geometry\"") && e.contains("\"pybullet\""), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_quick_figure_restricted_to_a_full_budget_grid_decides_on_those_cells_only() {
    // Quick: δt 2 is decided below δt 16 at T 8 but level with it at T 32; the full-budget
    // grid has T 32 only, so the restricted claim 2 is undecided where the whole is not.
    let runs = vec![("dt-aware-2-8".to_owned(), 1, 0.0), ("dt-aware-2-32".to_owned(), 1, 4.0)];
    let quick = Figure {
        cells: vec![
            cell(2.0, "dt-aware", 8.0, (0.0, 0.5), (0.0, 1.0)),
            cell(16.0, "dt-aware", 8.0, (4.0, 0.5), (0.0, 1.0)),
            cell(2.0, "dt-aware", 32.0, (4.0, 0.5), (0.0, 1.0)),
            cell(16.0, "dt-aware", 32.0, (4.2, 0.5), (0.0, 1.0)),
        ],
        curves: None,
        ran: Ran::Unrecorded,
        runs,
    };
    let full = Figure {
        cells: vec![
            cell(2.0, "dt-aware", 32.0, (9.0, 0.5), (0.0, 1.0)),
            cell(16.0, "dt-aware", 32.0, (9.0, 0.5), (0.0, 1.0)),
        ],
        curves: None,
        ran: Ran::Unrecorded,
        runs: Vec::new(),
    };
    assert_eq!(claim2(Some(&quick)).expect("computes").word, Word::Opposite);
    let same = quick.restricted_to(&full);
    assert_eq!(same.cells.iter().map(|c| c.batch_time_s).collect::<Vec<_>>(), vec![32.0, 32.0]);
    assert_eq!(same.runs, vec![("dt-aware-2-32".to_owned(), 1, 4.0)]);
    let v = claim2(Some(&same)).expect("computes");
    assert_eq!(v.word, Word::Undecided);
    assert!((v.numbers[0].value.mean + 0.2).abs() < 1e-9, "{:?}", v.numbers[0]);
}

#[test]
fn claim2_pools_smallest_against_dt0_and_counts_holm_corrected_pairs() {
    // At T = 8, n = 5 each: δt 2 is 3–4 below the others (t −4.2 to −5.7, df 8); the
    // others are within 1 of each other (|t| ≤ 1.4).
    let f = Figure {
        cells: vec![
            cell(2.0, "dt-aware", 8.0, (0.0, 0.5), (0.0, 1.0)),
            cell(4.0, "dt-aware", 8.0, (3.0, 0.5), (0.0, 1.0)),
            cell(8.0, "dt-aware", 8.0, (3.5, 0.5), (0.0, 1.0)),
            cell(16.0, "dt-aware", 8.0, (4.0, 0.5), (0.0, 1.0)),
        ],
        curves: None,
        ran: Ran::Unrecorded,
        runs: Vec::new(),
    };
    let v = claim2(Some(&f)).expect("computes");
    let n: Vec<f64> = v.numbers.iter().map(|q| q.value.mean).collect();
    // Pooled δt 2 − δt 16 = −4; 6 pairs; Holm keeps the three with δt 2 (raw p 0.0005,
    // 0.001, 0.003 × 6, 5, 4 < 0.05) and none of the others (raw p ≥ 0.2).
    assert_eq!(n, vec![-4.0, 6.0, 3.0, 3.0, 0.0]);
    assert!((v.numbers[0].value.df() - 8.0).abs() < 1e-9);
    assert_eq!(v.word, Word::Opposite, "a smaller δt decided lower is the claim's opposite");
}

#[test]
fn claim3_reports_the_seeds_of_its_deciding_cells_not_the_fewest_of_the_figure() {
    // Seeds added to δt 2 at the two smallest T only (30 each); δt 4 and T 64 keep 5.
    let with = |mut c: CellRow, n: usize| {
        c.seeds = n;
        c
    };
    let fig = |scheme: &str, shift: f64| Figure {
        cells: vec![
            with(cell(2.0, scheme, 8.0, (shift, 0.5), (0.0, 1.0)), 30),
            with(cell(2.0, scheme, 16.0, (shift, 0.5), (0.0, 1.0)), 30),
            cell(2.0, scheme, 64.0, (0.0, 0.5), (0.0, 1.0)),
            cell(4.0, scheme, 8.0, (0.0, 0.5), (0.0, 1.0)),
            cell(4.0, scheme, 16.0, (0.0, 0.5), (0.0, 1.0)),
        ],
        curves: None,
        ran: Ran::Unrecorded,
        runs: Vec::new(),
    };
    let v = claim3(Some(&fig("x", -1.0)), Some(&fig("dt-aware", 0.0))).expect("computes");
    assert_eq!(v.seeds, 30, "the verdict's n is that of the δt 2 cells at T 8 and 16");
}

#[test]
fn claim4_pools_over_batch_times_and_reads_the_sign() {
    let base = |o| cell(64.0, "dt-aware", 8.0, (o, 0.6), (o, 0.6));
    let fig3 = Figure {
        cells: vec![base(10.0), cell(64.0, "dt-aware", 16.0, (10.0, 0.8), (10.0, 0.8))],
        curves: None,
        ran: Ran::Unrecorded,
        runs: Vec::new(),
    };
    let fig7 = Figure {
        cells: vec![cell(64.0, "x", 8.0, (7.0, 0.8), (9.0, 0.8)), cell(64.0, "x", 16.0, (8.0, 0.6), (9.0, 0.6))],
        curves: None,
        ran: Ran::Unrecorded,
        runs: Vec::new(),
    };
    let v = claim4(Some(&fig7), Some(&fig3)).expect("computes");
    // Diffs −3 ± 1 and −2 ± 1: pooled −2.5 ± √2/2 = −2.5 ± 0.707, z −3.54.
    let d = v.numbers[0].value;
    assert!((d.mean + 2.5).abs() < 1e-12 && (d.se - 0.5f64.sqrt()).abs() < 1e-12, "{d:?}");
    assert_eq!(v.word, Word::Supported);
    let reversed = claim4(Some(&fig3), Some(&fig7)).expect("computes");
    assert_eq!(reversed.word, Word::Opposite);
}

#[test]
fn claim5_prefers_the_area_under_the_curve_when_written() {
    let mut cells = vec![
        cell(4.0, "default", 0.0, (100.0, 10.0), (0.0, 1.0)),
        cell(64.0, "default", 0.0, (10.0, 10.0), (0.0, 1.0)),
        cell(4.0, "dt-aware", 0.0, (90.0, 10.0), (0.0, 1.0)),
        cell(64.0, "dt-aware", 0.0, (80.0, 10.0), (0.0, 1.0)),
    ];
    let per_episode =
        claim5(Some(&Figure { cells: cells.clone(), curves: None, ran: Ran::Unrecorded, runs: Vec::new() }))
            .expect("computes");
    // More robust (worst 80 vs 10: t 4.9, df 8; spread 10 < 90) but higher at only one of
    // two δt (δt 4: −10 ± 14, undecided): partly.
    assert_eq!(per_episode.word, Word::Partly);
    let counts: Vec<f64> = per_episode.numbers[1..3].iter().map(|q| q.value.mean).collect();
    assert_eq!(counts, [1.0, 0.0], "higher at δt 64, lower at none");
    let better = vec![
        cell(4.0, "default", 0.0, (100.0, 2.0), (0.0, 1.0)),
        cell(64.0, "default", 0.0, (10.0, 2.0), (0.0, 1.0)),
        cell(4.0, "dt-aware", 0.0, (110.0, 2.0), (0.0, 1.0)),
        cell(64.0, "dt-aware", 0.0, (80.0, 2.0), (0.0, 1.0)),
    ];
    let v = claim5(Some(&Figure { cells: better, curves: None, ran: Ran::Unrecorded, runs: Vec::new() }))
        .expect("computes");
    assert_eq!(v.word, Word::Supported, "higher at both δt (Holm p 0.016 and < 0.001) and more robust");
    for c in &mut cells {
        c.overall_auc = Some(Est::of_cell(50.0, 10.0, 5));
    }
    let auc = claim5(Some(&Figure { cells, curves: None, ran: Ran::Unrecorded, runs: Vec::new() })).expect("computes");
    assert!(auc.measure.contains("area under the curve"));
    assert_eq!(auc.word, Word::Undecided, "equal areas: no difference decided");
}

#[test]
fn fig2_chooses_b_without_the_seed_it_tests() {
    // Two b at δt 2, three seeds. b 500 is best on average only because of seed 3's
    // outlier (40). Seeds 1 and 2, tested on the b the other seeds choose (b 500, lifted
    // by seed 3), lose 1 each; seed 3, tested on the b seeds 1–2 choose (b 2000), gets 0.
    let mk = |b: usize, mean: f64| CellRow {
        batch_size: b,
        key: format!("b{b}"),
        ..cell(2.0, "default", 0.0, (mean, 1.0), (0.0, 1.0))
    };
    let runs = vec![
        ("b2000".to_owned(), 1, 10.0),
        ("b2000".to_owned(), 2, 12.0),
        ("b2000".to_owned(), 3, 11.0),
        ("b500".to_owned(), 1, 9.0),
        ("b500".to_owned(), 2, 11.0),
        ("b500".to_owned(), 3, 40.0),
    ];
    let f = Figure { cells: vec![mk(2000, 11.0), mk(500, 20.0)], curves: None, ran: Ran::Unrecorded, runs };
    let v = claim_fig2(Some(&f), 2000).expect("computes");
    let loso = v.numbers.iter().find(|q| q.name.contains("without the tested seed")).expect("loso number");
    // Seed 1 out: b500 (11 + 40)/2 = 25.5 vs b2000 11.5 → b500: 9 − 10 = −1; seed 2 likewise
    // −1; seed 3 out: b500 10 vs b2000 11 → b2000: 0. Mean −2/3.
    assert!((loso.value.mean + 2.0 / 3.0).abs() < 1e-12, "{loso:?}");
    assert_eq!(v.word, Word::Undecided, "in-sample +9 would have looked like a gain");
    assert!(v.numbers[0].name.contains("at the grid's edge"), "{:?}", v.numbers[0].name);
}

#[test]
fn fig2_chooses_b_on_the_tuning_seeds_and_tests_it_on_the_others() {
    // δt 2: seeds 1–3 in every cell (the tuning set), seeds 4–6 at b 8000 and b 2000 only.
    // On seeds 1–3 b 8000 is best (14 against 12). b 2000's test seeds lift its cell mean to
    // 16.5, above b 8000's 15.0: choosing on cell means would pick the default and print 0.
    let mk = |b: usize, mean: f64| CellRow {
        batch_size: b,
        key: format!("b{b}"),
        ..cell(2.0, "default", 0.0, (mean, 1.0), (0.0, 1.0))
    };
    let mut runs = Vec::new();
    for (cell, values) in [
        ("b500", &[9.0, 11.0, 10.0][..]),
        ("b2000", &[11.0, 12.0, 13.0, 20.0, 21.0, 22.0]),
        ("b8000", &[13.0, 14.0, 15.0, 15.0, 17.0, 16.0]),
    ] {
        runs.extend(values.iter().enumerate().map(|(i, &v)| (cell.to_owned(), i as u64 + 1, v)));
    }
    let cells = vec![mk(500, 10.0), mk(2000, 16.5), mk(8000, 15.0)];
    let f = Figure { cells, curves: None, ran: Ran::Unrecorded, runs };
    let v = claim_fig2(Some(&f), 2000).expect("computes");
    assert!(v.numbers[0].name.contains("best b 8000 on seeds 1–3, at the grid's edge"), "{:?}", v.numbers[0].name);
    assert!((v.numbers[0].value.mean - 2.0).abs() < 1e-12, "in-sample on seeds 1–3: {:?}", v.numbers[0]);
    let test = &v.numbers[1];
    assert!(test.name.contains("on test seeds 4–6 (b chosen on seeds 1–3)"), "{:?}", test.name);
    // Paired over seeds 4–6: 15 − 20, 17 − 21, 16 − 22 = −5, −4, −6.
    assert!((test.value.mean + 5.0).abs() < 1e-12 && (test.value.se - (1.0f64 / 3.0).sqrt()).abs() < 1e-12, "{test:?}");
    assert!((test.value.df() - 2.0).abs() < 1e-9, "paired: df n − 1");
    assert_eq!(v.seeds, 3, "n is the test set's");
    assert_eq!(v.word, Word::Undecided);
}

#[test]
fn fig2_where_the_default_b_is_chosen_the_difference_is_zero_and_not_a_gain() {
    // b 2000 is best on seeds 1–3; its extra seeds would let leave-one-out pick b 500 for a
    // held-out seed, but the b chosen on the tuning seeds is the default: 0 on every seed.
    let mk =
        |b: usize| CellRow { batch_size: b, key: format!("b{b}"), ..cell(2.0, "default", 0.0, (0.0, 1.0), (0.0, 1.0)) };
    let mut runs = Vec::new();
    for (cell, values) in [("b500", &[9.0, 14.0, 9.5][..]), ("b2000", &[10.0, 12.0, 11.0, 30.0])] {
        runs.extend(values.iter().enumerate().map(|(i, &v)| (cell.to_owned(), i as u64 + 1, v)));
    }
    let f = Figure { cells: vec![mk(500), mk(2000)], curves: None, ran: Ran::Unrecorded, runs };
    let v = claim_fig2(Some(&f), 2000).expect("computes");
    let q = v.numbers.iter().find(|q| q.name.contains("0 by construction")).expect("the zero row");
    assert_eq!((q.value.mean, q.show()), (0.0, "0".to_owned()), "{q:?}");
    assert!(!v.numbers.iter().any(|q| q.name.contains("without the tested seed")), "no leave-one-out row");
    assert_eq!(v.word, Word::Undecided, "a δt where the default is chosen is no gain");
}

#[test]
fn quantities_show_counts_whole_and_other_values_to_a_tenth() {
    let q = |mean: f64, se: f64, name: &str| Quantity::est(name, Est::of_cell(mean, se, 5)).show();
    assert_eq!(q(60.0, f64::NAN, "pairs"), "60");
    assert_eq!(q(4924.358145230017, f64::NAN, "default: spread across δt"), "4924.4");
    // t 2.26 with df 4: p 0.087 (scipy.stats.t.sf(3.64/1.61, 4)·2), t(0.975, 4) = 2.776.
    assert_eq!(q(3.64, 1.61, "a − b"), "+3.6 ± 1.6 (95 % CI -0.8 to +8.1; df 4.0, p 0.087)");
    assert_eq!(q(948.91, 43.8, "worst"), "948.9 ± 43.8");
}
