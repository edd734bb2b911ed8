//! `global_pool_used`: false in a fresh process, true once a parallel projection ran (its own
//! test binary, so no other test touches rayon's global pool first).

use pbd_core::{global_pool_used, Constraints, Template};

#[test]
fn the_global_pool_is_reported_once_used() {
    let t = Template::grid(8, 8, 0.297, 0.21, 1.0).unwrap();
    let c = Constraints::from_template(&t);
    let mut x = t.rest().to_vec();
    c.project_with_threshold(&mut x, usize::MAX); // serial: the pool is not touched
    assert!(!global_pool_used(), "a serial projection must not start rayon's pool");
    c.project_with_threshold(&mut x, 1); // threaded if the pool has more than one thread
    assert!(global_pool_used(), "a threaded projection asks the pool for its threads");
}
