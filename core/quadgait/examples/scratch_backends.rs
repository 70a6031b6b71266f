#![allow(missing_docs, clippy::print_stdout)]
use quadgait::mpc::{ConvexMpc, MpcBackend, MpcConfig, MpcProblem};
use std::time::Instant;
const FEET: [[f64; 3]; 4] = [[0.3, 0.166, -0.44],[0.3, -0.166, -0.44],[-0.3, 0.166, -0.44],[-0.3, -0.166, -0.44]];
struct Case { x0: [f64; 13], x_ref: Vec<[f64; 13]>, contact: Vec<[bool; 4]>, r_foot: Vec<[[f64; 3]; 4]> }
fn trot_case(horizon: usize, phase: usize, push: bool) -> Case {
    let dt = 1.0 / 30.0; let speed = 0.5;
    let mut x0 = [0.0; 13]; x0[5] = 0.44; x0[9] = speed; x0[12] = -9.81;
    let x_ref = (1..=horizon).map(|k| { let mut x = x0; x[3] = speed * dt * k as f64; x }).collect();
    if push { x0[0] = 0.2; x0[6] = 1.0; x0[10] = 1.0; }
    let contact = (0..horizon).map(|k| if (phase + k) % 10 < 5 { [true, false, false, true] } else { [false, true, true, false] }).collect();
    let r_foot = (0..horizon).map(|k| FEET.map(|f| [f[0] - speed * dt * k as f64, f[1], f[2]])).collect();
    Case { x0, x_ref, contact, r_foot }
}
fn problem(c: &Case) -> MpcProblem<'_> {
    MpcProblem { x0: c.x0, x_ref: &c.x_ref, contact: &c.contact, r_foot: &c.r_foot, normal: [[0.0, 0.0, 1.0]; 4], mass: 32.5,
      inertia_body: [[0.46, 0.0, 0.0], [0.0, 2.57, 0.0], [0.0, 0.0, 2.68]], yaw: c.x0[2] }
}
fn main() {
    for horizon in [10, 16] { for push in [false, true] {
        let cases: Vec<Case> = (0..10).map(|p| trot_case(horizon, p, push)).collect();
        let mut reference = ConvexMpc::new(MpcConfig::builder().horizon(horizon).tolerance(1e-8).build().unwrap()).unwrap();
        let tol: f64 = std::env::var("TOL").ok().and_then(|v| v.parse().ok()).unwrap_or(1e-9); let mut fast = ConvexMpc::new(MpcConfig::builder().horizon(horizon).backend(MpcBackend::Condensed).condensed_tolerance(tol).build().unwrap()).unwrap();
        let mut clar = ConvexMpc::new(MpcConfig::builder().horizon(horizon).build().unwrap()).unwrap();
        let mut maxerr = 0.0f64; let mut iters = vec![];
        for c in &cases {
            let r = reference.solve(&problem(c)).unwrap().clone();
            let f = fast.solve(&problem(c)).unwrap().clone();
            iters.push(f.iterations);
            for (a, b) in r.forces.iter().zip(&f.forces) { for l in 0..4 { for j in 0..3 { maxerr = maxerr.max((a[l][j]-b[l][j]).abs()); } } }
        }
        let time = |m: &mut ConvexMpc| { let mut t = vec![]; for i in 0..2000 { let s = Instant::now(); m.solve(&problem(&cases[i % 10])).unwrap(); t.push(s.elapsed().as_secs_f64()*1e6);} t.sort_by(f64::total_cmp); (t[1000], t[1900]) };
        let tf = time(&mut fast); let tc = if std::env::var("FAST").is_ok() { (0.0, 0.0) } else { time(&mut clar) };
        println!("N={horizon} push={push}: maxerr {maxerr:.2e} N, iters {iters:?}, fallbacks {}, fast p50/p95 {:.0}/{:.0} us, clarabel {:.0}/{:.0} us", fast.backend_fallbacks(), tf.0, tf.1, tc.0, tc.1);
    }}
}
