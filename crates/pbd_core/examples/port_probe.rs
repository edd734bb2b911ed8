//! What the AVX-512 kernel's instructions cost on this CPU (issue 13): the
//! clock from a chain of dependent `imul` (3 cycles each), then the
//! throughput of the kernel's instruction classes alone and mixed, in
//! cycles per loop iteration (thread CPU time, medians of 7 runs), beside
//! what the textbook port model of Sapphire Rapids gives (512-bit FMA on
//! ports 0 and 5, shuffles on 5, two vector loads and two stores per cycle,
//! stores to different cache lines one per cycle); then the latency of the
//! links of the kernel's dependent chain (arithmetic, shuffles, a store and
//! the load that reads it back), in cycles per link. benches/README.md reads
//! the results.
//! `cargo run --release -p pbd_core --example port_probe` (x86-64 with AVX-512).

#[cfg(target_arch = "x86_64")]
mod probe {
    use std::arch::asm;

    const ITERS: u64 = 20_000_000;

    #[repr(C, align(64))]
    struct Buf([f64; 512]);

    fn thread_cpu_s() -> f64 {
        let mut t = libc::timespec { tv_sec: 0, tv_nsec: 0 };
        // SAFETY: a valid clock id and a valid out-pointer.
        let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &raw mut t) };
        assert_eq!(rc, 0, "clock_gettime");
        t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
    }

    /// Median seconds per iteration of `f(ITERS)`.
    fn time(f: &dyn Fn(u64)) -> f64 {
        let mut v: Vec<f64> = (0..7)
            .map(|_| {
                let t0 = thread_cpu_s();
                f(ITERS);
                (thread_cpu_s() - t0) / ITERS as f64
            })
            .collect();
        v.sort_by(f64::total_cmp);
        v[3]
    }

    /// A loop of `n` iterations around the instructions `$body`, `{p}` the buffer.
    macro_rules! probe {
        ($body:expr) => {
            |n: u64| {
                let mut buf = Buf([0.0; 512]);
                let p = buf.0.as_mut_ptr();
                // SAFETY: the body reads and writes the first 4 KiB of `buf` only and clobbers the listed registers.
                unsafe {
                    asm!(
                        "vxorpd zmm0, zmm0, zmm0 /* {p} */",
                        "2:",
                        $body,
                        "dec {n}",
                        "jnz 2b",
                        n = inout(reg) n => _, p = in(reg) p,
                        out("zmm0") _, out("zmm1") _, out("zmm2") _, out("zmm3") _, out("zmm4") _,
                        out("zmm5") _, out("zmm6") _, out("zmm7") _, out("zmm8") _, out("zmm9") _,
                        out("zmm10") _, out("zmm11") _, out("zmm12") _, out("zmm13") _, out("zmm14") _,
                        out("zmm15") _, out("zmm16") _, out("rax") _,
                        options(nostack),
                    );
                }
                std::hint::black_box(&buf);
            }
        };
    }

    /// 8 independent FMAs of one width.
    macro_rules! fma8 {
        ("zmm") => {
            "vfmadd231pd zmm9, zmm0, zmm0\nvfmadd231pd zmm10, zmm0, zmm0\nvfmadd231pd zmm11, zmm0, zmm0\nvfmadd231pd zmm12, zmm0, zmm0\nvfmadd231pd zmm13, zmm0, zmm0\nvfmadd231pd zmm14, zmm0, zmm0\nvfmadd231pd zmm15, zmm0, zmm0\nvfmadd231pd zmm16, zmm0, zmm0\n"
        };
        ("ymm") => {
            "vfmadd231pd ymm9, ymm0, ymm0\nvfmadd231pd ymm10, ymm0, ymm0\nvfmadd231pd ymm11, ymm0, ymm0\nvfmadd231pd ymm12, ymm0, ymm0\nvfmadd231pd ymm13, ymm0, ymm0\nvfmadd231pd ymm14, ymm0, ymm0\nvfmadd231pd ymm15, ymm0, ymm0\nvfmadd231pd ymm16, ymm0, ymm0\n"
        };
    }

    /// The instructions `$s` four or eight times.
    macro_rules! x4 {
        ($s:expr) => {
            concat!($s, $s, $s, $s)
        };
    }
    macro_rules! x8 {
        ($s:expr) => {
            concat!($s, $s, $s, $s, $s, $s, $s, $s)
        };
    }

    /// 8 ymm stores, two to each of 4 cache lines.
    macro_rules! stores_paired {
        () => {
            "vmovapd [{p}+0], ymm0\nvmovapd [{p}+32], ymm0\nvmovapd [{p}+64], ymm0\nvmovapd [{p}+96], ymm0\nvmovapd [{p}+128], ymm0\nvmovapd [{p}+160], ymm0\nvmovapd [{p}+192], ymm0\nvmovapd [{p}+224], ymm0\n"
        };
    }

    macro_rules! stores_apart {
        () => {
            "vmovapd [{p}], ymm0\nvmovapd [{p}+64], ymm0\nvmovapd [{p}+128], ymm0\n\
        vmovapd [{p}+192], ymm0\nvmovapd [{p}+256], ymm0\nvmovapd [{p}+320], ymm0\nvmovapd [{p}+384], ymm0\n\
        vmovapd [{p}+448], ymm0\n"
        };
    }

    /// A probe's name, the textbook model's cycles (for a chain: its links) and the loop.
    type Row<'a> = (&'a str, f64, &'a dyn Fn(u64));

    pub fn main() {
        let imul = time(&probe!("imul rax, rax\nimul rax, rax\nimul rax, rax\nimul rax, rax\n"));
        let ns_per_cycle = imul / 12.0;
        println!("clock {:.2} GHz (4 dependent imul per iteration, 3 cycles each)", 1e-9 / ns_per_cycle);
        let rows: [Row<'_>; 11] = [
            ("8 zmm FMA", 4.0, &probe!(fma8!("zmm"))),
            ("8 vpermpd zmm", 8.0, &probe!("vpermpd zmm1, zmm2, zmm0\nvpermpd zmm3, zmm2, zmm0\nvpermpd zmm4, zmm2, zmm0\nvpermpd zmm5, zmm2, zmm0\nvpermpd zmm6, zmm2, zmm0\nvpermpd zmm7, zmm2, zmm0\nvpermpd zmm8, zmm2, zmm0\nvpermpd zmm1, zmm2, zmm0\n")),
            ("4 vrsqrt14pd zmm", 8.0, &probe!("vrsqrt14pd zmm1, zmm0\nvrsqrt14pd zmm2, zmm0\nvrsqrt14pd zmm3, zmm0\nvrsqrt14pd zmm4, zmm0\n")),
            ("8 vinsertf64x4 from memory + 8 zmm FMA", 8.0, &probe!(concat!("vinsertf64x4 zmm1, zmm0, [{p}+1024], 1\nvinsertf64x4 zmm2, zmm0, [{p}+1088], 1\nvinsertf64x4 zmm3, zmm0, [{p}+1152], 1\nvinsertf64x4 zmm4, zmm0, [{p}+1216], 1\nvinsertf64x4 zmm5, zmm0, [{p}+1280], 1\nvinsertf64x4 zmm6, zmm0, [{p}+1344], 1\nvinsertf64x4 zmm7, zmm0, [{p}+1408], 1\nvinsertf64x4 zmm8, zmm0, [{p}+1472], 1\n", fma8!("zmm")))),
            ("8 ymm loads", 4.0, &probe!("vmovapd ymm1, [{p}]\nvmovapd ymm2, [{p}+64]\nvmovapd ymm3, [{p}+128]\nvmovapd ymm4, [{p}+192]\nvmovapd ymm5, [{p}+256]\nvmovapd ymm6, [{p}+320]\nvmovapd ymm7, [{p}+384]\nvmovapd ymm8, [{p}+448]\n")),
            ("8 ymm stores, 8 lines", 8.0, &probe!(stores_apart!())),
            ("8 ymm stores, 2 per line", 4.0, &probe!(stores_paired!())),
            ("8 ymm stores, 2 per line + 8 ymm FMA", 4.0, &probe!(concat!(stores_paired!(), fma8!("ymm")))),
            ("8 ymm stores, 2 per line + 8 zmm FMA", 4.0, &probe!(concat!(stores_paired!(), fma8!("zmm")))),
            ("8 vextractf64x4 to memory, 8 lines", 8.0, &probe!("vextractf64x4 [{p}], zmm0, 1\nvextractf64x4 [{p}+64], zmm0, 1\nvextractf64x4 [{p}+128], zmm0, 1\nvextractf64x4 [{p}+192], zmm0, 1\nvextractf64x4 [{p}+256], zmm0, 1\nvextractf64x4 [{p}+320], zmm0, 1\nvextractf64x4 [{p}+384], zmm0, 1\nvextractf64x4 [{p}+448], zmm0, 1\n")),
            ("8 ymm FMA with a {1to4} memory operand", 4.0, &probe!("vfmadd231pd ymm1, ymm0, [{p}]{{1to4}}\nvfmadd231pd ymm2, ymm0, [{p}+8]{{1to4}}\nvfmadd231pd ymm3, ymm0, [{p}+16]{{1to4}}\nvfmadd231pd ymm4, ymm0, [{p}+24]{{1to4}}\nvfmadd231pd ymm5, ymm0, [{p}+32]{{1to4}}\nvfmadd231pd ymm6, ymm0, [{p}+40]{{1to4}}\nvfmadd231pd ymm7, ymm0, [{p}+48]{{1to4}}\nvfmadd231pd ymm8, ymm0, [{p}+56]{{1to4}}\n")),
        ];
        println!("{:<44} {:>8} {:>9}", "per iteration", "cycles", "model");
        for (name, expected, f) in rows {
            println!("{name:<44} {:>8.2} {expected:>9.1}", time(f) / ns_per_cycle);
        }
        // Latencies: each loop iteration is one chain of `links` dependent links.
        let chains: [Row<'_>; 17] = [
            ("vfmadd231pd zmm (accumulator)", 8.0, &probe!(x8!("vfmadd231pd zmm1, zmm0, zmm0\n"))),
            ("vaddpd zmm", 8.0, &probe!(x8!("vaddpd zmm1, zmm1, zmm0\n"))),
            ("vmulpd zmm", 8.0, &probe!(x8!("vmulpd zmm1, zmm1, zmm0\n"))),
            ("vrsqrt14pd zmm", 8.0, &probe!(x8!("vrsqrt14pd zmm1, zmm1\n"))),
            ("vpermpd zmm, index register", 8.0, &probe!(x8!("vpermpd zmm1, zmm2, zmm1\n"))),
            ("vpermpd zmm, immediate", 8.0, &probe!(x8!("vpermpd zmm1, zmm1, 0x55\n"))),
            ("vshuff64x2 zmm", 8.0, &probe!(x8!("vshuff64x2 zmm1, zmm1, zmm1, 0x4e\n"))),
            ("vunpcklpd zmm", 8.0, &probe!(x8!("vunpcklpd zmm1, zmm1, zmm1\n"))),
            ("ymm store, ymm load back", 4.0, &probe!(x4!("vmovapd [{p}], ymm1\nvmovapd ymm1, [{p}]\n"))),
            (
                "vextractf64x4 store, ymm load back",
                4.0,
                &probe!(x4!("vextractf64x4 [{p}], zmm1, 1\nvmovapd ymm1, [{p}]\n")),
            ),
            (
                "ymm store, vinsertf64x4 load back",
                4.0,
                &probe!(x4!("vmovapd [{p}], ymm1\nvinsertf64x4 zmm1, zmm1, [{p}], 1\n")),
            ),
            (
                "vextractf64x4 to ymm, store, load back",
                4.0,
                &probe!(x4!("vextractf64x4 ymm2, zmm1, 1\nvmovapd [{p}], ymm2\nvmovapd ymm1, [{p}]\n")),
            ),
            (
                "ymm store, load back, vinsertf64x4 register",
                4.0,
                &probe!(x4!("vmovapd [{p}], ymm1\nvmovapd ymm2, [{p}]\nvinsertf64x4 zmm1, zmm1, ymm2, 1\n")),
            ),
            ("vpermt2pd zmm", 8.0, &probe!(x8!("vpermt2pd zmm1, zmm2, zmm1\n"))),
            ("vshufpd zmm", 8.0, &probe!(x8!("vshufpd zmm1, zmm1, zmm1, 0x55\n"))),
            ("vmovddup zmm", 8.0, &probe!(x8!("vmovddup zmm1, zmm1\n"))),
            ("vpermilpd zmm, immediate", 8.0, &probe!(x8!("vpermilpd zmm1, zmm1, 0x55\n"))),
        ];
        println!("{:<44} {:>8}", "latency of one link of a dependent chain", "cycles");
        for (name, links, f) in chains {
            println!("{name:<44} {:>8.2}", time(f) / ns_per_cycle / links);
        }
    }
}

fn main() {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            probe::main();
            return;
        }
    }
    println!("port_probe needs x86-64 with AVX-512");
}
