//! A process `fork()`ed after rayon's global pool started (what Python's `multiprocessing` does
//! by default on Linux before 3.14) infers from scratch: the maximum-depth start's parallel
//! iterator waited forever there for the pool's threads, which a fork does not copy; it now runs
//! serially in such a child. Its own test binary, so that no other test's threads are forked.

#![cfg(unix)]

use std::time::{Duration, Instant};

use pbd_core::init::max_depth_start;
use pbd_core::{global_pool_used, KnownPoints, Observations, Template, Vec3};

#[test]
fn a_forked_child_infers_from_scratch_after_its_parent_did() {
    let template = Template::grid(30, 30, 0.297, 0.210, 1.0).unwrap();
    let n = template.len();
    let rays: Vec<Vec3> = template.rest().iter().map(|p| Vec3::new(p.x, p.y, 0.5).normalize()).collect();
    let obs = Observations::new((0..n).collect(), &rays, n).unwrap();
    let known = KnownPoints::new(Vec::new(), Vec::new(), n).unwrap();
    let parent = max_depth_start(template.rest(), &obs, &known).unwrap();
    assert!(global_pool_used(), "the start runs on rayon's pool in the parent");
    // SAFETY: the child only computes and leaves with _exit (no destructors, no test harness).
    let pid = unsafe { libc::fork() };
    assert!(pid >= 0, "fork failed");
    if pid == 0 {
        let same = max_depth_start(template.rest(), &obs, &known).is_ok_and(|child| child == parent);
        unsafe { libc::_exit(i32::from(!same)) };
    }
    let start = Instant::now();
    let mut status = 0;
    while unsafe { libc::waitpid(pid, &raw mut status, libc::WNOHANG) } == 0 {
        if start.elapsed() > Duration::from_secs(30) {
            unsafe {
                libc::kill(pid, libc::SIGKILL);
                libc::waitpid(pid, &raw mut status, 0);
            }
            panic!("the forked child's from-scratch start did not finish in 30 s");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0, "the child's start differs (status {status})");
}
