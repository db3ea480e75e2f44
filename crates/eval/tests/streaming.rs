//! `StreamingEval` (predictions scored batch by batch, issue 10's bounded-memory eval)
//! gives the report `evaluate` gives on the same scenes, to the bit, whatever the batch
//! size, the thread count or the order of the predictions; its errors are `evaluate`'s.

use eval::bench::{PairSettings, generate_pairs};
use eval::{EvalError, EvalOptions, Protocol, StreamingEval, evaluate};
use scene::Scene;

fn streamed(
    gt: &[Scene],
    pred: &[Scene],
    batch: usize,
    opts: &EvalOptions,
) -> Result<eval::Report, EvalError> {
    let protocol = Protocol::stsu_v1();
    let mut s = StreamingEval::new(gt, &[], None, &protocol, opts)?;
    for b in pred.chunks(batch) {
        s.add(b, &[])?;
    }
    s.finish()
}

#[test]
fn batches_give_the_whole_evaluation_bit_for_bit() {
    let (gt, mut pred) = generate_pairs(7, 60, &PairSettings::default());
    let opts = EvalOptions::default();
    let whole = evaluate(&gt, &pred, &[], &Protocol::stsu_v1(), &opts)
        .expect("evaluate")
        .to_json_pretty();
    for (batch, threads) in [(1, 1), (7, 2), (60, 3), (100, 1)] {
        let opts = EvalOptions {
            threads,
            ..EvalOptions::default()
        };
        let r = streamed(&gt, &pred, batch, &opts).expect("stream");
        assert!(
            r.to_json_pretty() == whole,
            "batch {batch}, {threads} threads"
        );
    }
    pred.reverse();
    let r = streamed(&gt, &pred, 8, &opts).expect("stream");
    assert!(r.to_json_pretty() == whole, "predictions in another order");
}

#[test]
fn missing_unknown_and_repeated_predictions() {
    let (gt, pred) = generate_pairs(3, 10, &PairSettings::default());
    let opts = EvalOptions::default();
    let e = streamed(&gt, &pred[..8], 3, &opts).expect_err("two missing");
    assert!(
        matches!(&e, EvalError::MissingPredictions { count: 2, first } if *first == gt[8].token),
        "{e}"
    );
    let allow = EvalOptions {
        allow_missing: true,
        ..EvalOptions::default()
    };
    let whole = evaluate(&gt, &pred[..8], &[], &Protocol::stsu_v1(), &allow).expect("evaluate");
    let r = streamed(&gt, &pred[..8], 3, &allow).expect("allowed");
    assert_eq!(r.missing_predictions, 2);
    assert!(r.to_json_pretty() == whole.to_json_pretty());

    let mut unknown = pred.clone();
    unknown[4].token = "nowhere".into();
    let e = streamed(&gt, &unknown, 3, &opts).expect_err("unknown");
    assert!(
        matches!(&e, EvalError::UnknownToken { index: 4, .. }),
        "{e}"
    );
    let mut twice = pred.clone();
    twice[6] = twice[1].clone();
    let e = streamed(&gt, &twice, 3, &opts).expect_err("twice");
    assert!(matches!(&e, EvalError::DuplicatePrediction { .. }), "{e}");
    let openlane = Protocol::resolve("openlane-v2").expect("openlane-v2");
    assert!(StreamingEval::new(&gt, &[], None, &openlane, &opts).is_err());
}
