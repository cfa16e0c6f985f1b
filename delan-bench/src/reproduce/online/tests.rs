use super::*;
use crate::reproduce::report::Verdict;

fn crit() -> Criteria {
    Profile::named("quick").unwrap().criteria
}

/// A cosine experiment whose runs have these mean errors per model at every scale
/// (scale 1: 1x, growing linearly).
fn cosine(errors: &[(Row, f64)]) -> Cosine {
    let scales = vec![1.0, 2.0];
    let runs = errors
        .iter()
        .flat_map(|&(ref model, e)| {
            let scales = scales.clone();
            (0..3).map(move |seed| CosineRun {
                model: model.to_string(),
                seed,
                errors: COSINES
                    .iter()
                    .flat_map(|k| scales.iter().map(move |&s| (label(k, s), e * s)))
                    .collect(),
                train_history: vec![e],
                wall_seconds: 0.0,
            })
        })
        .collect();
    Cosine {
        robot: "wam7".into(),
        models: first_edition_models(),
        plant: PlantConfig::default(),
        scales,
        seeds: 3,
        iterations: 1,
        steps_per_trajectory: 1,
        beta: 0.1,
        duration: 1.0,
        runs,
    }
}

#[test]
fn a_learner_that_does_not_beat_pd_on_its_training_trajectories_is_a_failed_set_up() {
    // Both learners beat PD-only on their training cosines: the claims get verdicts
    // (the FF-NN is lowest at 1x, so the first one holds).
    let ok = cosine(&[
        (Row::Pd, 100.0),
        (Row::Rne, 50.0),
        (Row::Delan, 20.0),
        (Row::Ffnn, 10.0),
    ]);
    let claims = claims_cosine_wam(&ok, &crit());
    assert!(claims.iter().all(|c| c.set_up_failed.is_none()));
    assert!(claims[0].held, "{}", claims[0].measured);
    // DeLaN worse than PD-only on its own training cosines: no verdict, the numbers said.
    let bad = cosine(&[
        (Row::Pd, 100.0),
        (Row::Rne, 50.0),
        (Row::Delan, 150.0),
        (Row::Ffnn, 10.0),
    ]);
    for c in claims_cosine_wam(&bad, &crit())
        .into_iter()
        .chain(claims_cosine_two_link(&bad, &crit()))
    {
        assert!(!c.held);
        let why = c.set_up_failed.expect("set-up failed");
        assert!(
            why.contains("DeLaN 150") && why.contains("PD-only 100"),
            "{why}"
        );
        assert!(!why.contains("FF-NN"), "{why}");
    }
}

#[test]
fn the_character_claims_are_gated_on_the_training_characters() {
    let run = |model: Row, n: usize, seed: u64, train: f64| CharacterRun {
        model: model.to_string(),
        n,
        seed,
        train: vec![],
        test: BTreeMap::from([("a".to_string(), train * 2.0)]),
        test_mean: train * 2.0,
        train_mean: train,
        wall_seconds: 0.0,
    };
    let mut c = Characters {
        models: first_edition_models(),
        sizes: vec![1],
        seeds: 1,
        test: vec!["a".into()],
        iterations: 1,
        steps_per_trajectory: 1,
        character_duration: 1.0,
        runs: vec![
            run(Row::Pd, 0, 0, 100.0),
            run(Row::Rne, 0, 0, 1.0),
            run(Row::Delan, 1, 0, 2.0),
            run(Row::Ffnn, 1, 0, 3.0),
        ],
        paths: vec![],
    };
    let claims = claims_characters(&c, &crit());
    // Sizes without 6 and 10: the n = 6 vs n = 10 claim (the last) cannot be judged.
    let (similar, claims) = claims.split_last().unwrap();
    assert!(similar
        .set_up_failed
        .as_ref()
        .unwrap()
        .contains("lack 6 or 10"));
    assert!(claims.iter().all(|c| c.set_up_failed.is_none()));
    assert!(claims.iter().all(|c| c.held), "{claims:?}");
    // PD-only's reference is its test error (200): PD executes no training characters.
    c.runs[3].train_mean = 200.0; // the FF-NN ties PD-only: it did not learn
    for cl in claims_characters(&c, &crit()) {
        assert!(!cl.held);
        let why = cl.set_up_failed.unwrap();
        assert!(why.contains("FF-NN (n=1) 200 >= PD-only 200"), "{why}");
        assert!(!why.contains("DeLaN"), "{why}");
    }
}

/// Character runs: PD 100 and RNE 0.1 on every character; DeLaN and the FF-NN with
/// these errors per test character (3 seeds around the median), at n = 1 and 6.
fn characters(delan: &[f64], ffnn: &[f64]) -> Characters {
    let test: Vec<String> = (0..delan.len()).map(|i| format!("c{i}")).collect();
    let run = |model: Row, n: usize, seed: u64, e: &[f64]| {
        let spread = [0.5, 1.0, 3.0][seed as usize];
        let per: BTreeMap<String, f64> = test
            .iter()
            .zip(e)
            .map(|(l, x)| (l.clone(), x * spread))
            .collect();
        CharacterRun {
            model: model.to_string(),
            n,
            seed,
            train: vec![],
            test_mean: mean(&per.values().copied().collect::<Vec<_>>()),
            test: per,
            train_mean: 1.0,
            wall_seconds: 0.0,
        }
    };
    let mut runs = vec![
        run(Row::Pd, 0, 1, &vec![100.0; delan.len()]),
        run(Row::Rne, 0, 1, &vec![0.1; delan.len()]),
    ];
    for n in [1, 6] {
        for seed in 0..3 {
            runs.push(run(Row::Delan, n, seed, delan));
            runs.push(run(Row::Ffnn, n, seed, ffnn));
        }
    }
    Characters {
        models: first_edition_models(),
        sizes: vec![1, 6],
        seeds: 3,
        test,
        iterations: 1,
        steps_per_trajectory: 1,
        character_duration: 1.0,
        runs,
        paths: vec![],
    }
}

#[test]
fn every_character_means_every_character() {
    // DeLaN lower on each of three characters: all three claims hold.
    let ok = claims_characters(&characters(&[1.0, 2.0, 3.0], &[2.0, 3.0, 4.0]), &crit());
    assert_eq!(ok.len(), 4);
    assert!(ok[..3].iter().all(|c| c.held), "{ok:?}");
    assert!(
        ok[1].measured.contains("lower on 6 of 6"),
        "{}",
        ok[1].measured
    );
    // Lower on the mean but not on c1: the mean claim holds, the per-character one
    // does not, and names the character at both sizes.
    let one = claims_characters(&characters(&[1.0, 3.5, 1.0], &[3.0, 3.0, 3.0]), &crit());
    assert!(one[0].held, "{}", one[0].measured);
    assert!(!one[1].held);
    assert!(
        one[1]
            .measured
            .contains("n=1 'c1': DeLaN 3.50 vs FF-NN 3.00")
            && one[1].measured.contains("n=6 'c1'")
            && one[1].measured.contains("lower on 4 of 6"),
        "{}",
        one[1].measured
    );
    // A tie is not "outperforms".
    let tie = claims_characters(&characters(&[1.0, 3.0, 1.0], &[3.0, 3.0, 3.0]), &crit());
    assert!(!tie[1].held);
    // PD 100 vs the worse learned model's mean 3: 33x passes 10x, fails a 50x criterion.
    assert!(one[2].held);
    let strict = Criteria {
        pd_factor_min: 50.0,
        ..crit()
    };
    let s = claims_characters(&characters(&[1.0, 3.5, 1.0], &[3.0, 3.0, 3.0]), &strict);
    assert!(
        !s[2].held && s[2].measured.contains(">= 50"),
        "{}",
        s[2].measured
    );
}

#[test]
fn six_characters_are_similar_to_ten_within_the_stated_factor_either_way() {
    // DeLaN's errors at n = 6 are k times its errors at n = 10.
    let at = |k: f64| {
        let mut c = characters(&[1.0, 2.0, 3.0], &[2.0, 3.0, 4.0]);
        c.sizes = vec![6, 10];
        for r in &mut c.runs {
            if r.n == 1 {
                r.n = 10;
            } else if r.n == 6 && r.model == Row::Delan {
                r.test.values_mut().for_each(|v| *v *= k);
                r.test_mean *= k;
            }
        }
        let claims = claims_characters(&c, &crit());
        let last = claims.last().unwrap().clone();
        assert!(last.claim.contains("n = 6 is similar"), "{}", last.claim);
        last
    };
    let factor = crit().online_similar_factor_max;
    assert_eq!(factor, 2.0);
    // The seeds' spread is the same at both sizes, so every resample sees the ratio k.
    assert_eq!(at(1.5).verdict(), Verdict::Held);
    assert_eq!(at(1.0 / 1.5).verdict(), Verdict::Held);
    assert_eq!(at(5.0).verdict(), Verdict::NotHeld);
    // Much better with fewer characters is not "similar" either.
    assert_eq!(at(0.2).verdict(), Verdict::NotHeld);
    assert!(
        at(1.5).measured.contains("at most 2"),
        "{}",
        at(1.5).measured
    );
}

#[test]
fn the_ablation_is_reported_beside_the_verdict_and_never_decides_it() {
    let base = [
        (Row::Pd, 100.0),
        (Row::Rne, 5.0),
        (Row::Delan, 20.0),
        (Row::Ffnn, 10.0),
    ];
    let without = claims_cosine_two_link(&cosine(&base), &crit());
    let mut with = cosine(&base);
    with.runs.extend(cosine(&[(Row::DelanSoftplus, 6.0)]).runs);
    let claims = claims_cosine_two_link(&with, &crit());
    for (a, b) in without.iter().zip(&claims) {
        assert_eq!(a.verdict(), b.verdict());
        assert!(!a.measured.contains("Ablation"));
    }
    // 6 * 2 / (5 * 2) = 1.2 at 2x.
    assert!(
        claims[1]
            .measured
            .contains("`delan-softplus` (the thesis' DeLaN with SoftPlus hidden layers) / RNE 2x 1.20 [1.20, 1.20]"),
        "{}",
        claims[1].measured
    );
}

#[test]
fn comparable_to_the_analytical_model_within_the_stated_factor() {
    // `cosine` makes errors e * scale: DeLaN 20 -> 40 at 2x against RNE 5 -> 10: 4x.
    let c = cosine(&[
        (Row::Pd, 100.0),
        (Row::Rne, 5.0),
        (Row::Delan, 20.0),
        (Row::Ffnn, 10.0),
    ]);
    let claims = claims_cosine_two_link(&c, &crit());
    assert_eq!(claims.len(), 2);
    assert!(claims[1].held, "{}", claims[1].measured);
    assert!(
        claims[1]
            .measured
            .contains("2x: DeLaN 40.0 / RNE 10.0 = 4.0"),
        "{}",
        claims[1].measured
    );
    let tight = Criteria {
        rne_comparable_factor: 3.0,
        ..crit()
    };
    let claims = claims_cosine_two_link(&c, &tight);
    assert!(!claims[1].held && claims[1].measured.contains("at most 3x"));
    // Growth: both grow 2x from 1x to 2x, so DeLaN's is not smaller.
    assert!(!claims[0].held);
}

#[test]
fn the_wam_scales_come_from_the_profile() {
    // DeLaN 20 s vs FF-NN 10 s at every scale s: never lower, from 2x or from 3x.
    let c = cosine(&[
        (Row::Pd, 100.0),
        (Row::Rne, 50.0),
        (Row::Delan, 20.0),
        (Row::Ffnn, 10.0),
    ]);
    assert!(!claims_cosine_wam(&c, &crit())[1].held);
    // No scale at or above 3x: nothing to hold the claim with.
    let from3 = Criteria {
        wam_high_scale_min: 3.0,
        ..crit()
    };
    let cl = claims_cosine_wam(&c, &from3);
    assert!(
        !cl[1].held && cl[1].measured.contains(">= 3"),
        "{}",
        cl[1].measured
    );
    let better = cosine(&[
        (Row::Pd, 100.0),
        (Row::Rne, 50.0),
        (Row::Delan, 10.0),
        (Row::Ffnn, 20.0),
    ]);
    assert!(claims_cosine_wam(&better, &crit())[1].held);
}
