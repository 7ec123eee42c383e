"""Compare the 'physical' and 'hall2016' presets: Mdot_max(R) and disc-to-star mass ratios q, against
Hall et al. (2016) and the independent re-implementation quoted in the issue. Prints a markdown table
(pasted into docs/disc.md).

    python3 experiments/disc_presets_table.py
"""

import numpy as np

import sgdisc

PAPER_Q = {2.8e-7: 0.34, 1.0e-7: 0.25, 5.0e-8: 0.21}
INDEP_Q = {2.8e-7: 0.16, 1.0e-7: 0.13, 5.0e-8: 0.12}


def main():
    print("| preset | r_in [au] | Ṁ_max(50 au) | Ṁ_max(100 au) | Ṁ_max(200 au) | q(2.8e-7) | q(1e-7) | q(5e-8) |")
    print("|---|---|---|---|---|---|---|---|")
    results = {}
    for preset in ("hall2016", "physical"):
        for r_in in (1.0, 0.1):
            m, _ = sgdisc.max_mdot(np.array([50.0, 100.0, 200.0]), preset=preset, r_in=r_in)
            prof = sgdisc.solve_disc(np.array(list(PAPER_Q)), 100.0, preset=preset, r_in=r_in)
            q = np.asarray(sgdisc.mass_ratio(prof))
            results[(preset, r_in)] = (m, q)
            print(f"| {preset} | {r_in:g} | {m[0]:.3g} | {m[1]:.3g} | {m[2]:.3g} | {q[0]:.3f} | {q[1]:.3f} | {q[2]:.3f} |")
    print("\nRatios at r_in = 1 au (R = 100 au):")
    m_h, q_h = results[("hall2016", 1.0)]
    m_p, q_p = results[("physical", 1.0)]
    print(f"  hall2016 Mdot_max / paper 2.8e-7 = {m_h[1] / 2.8e-7:.3f};  / independent 3.1e-7 = {m_h[1] / 3.1e-7:.3f}")
    print("  hall2016 q / paper q       = " + ", ".join(f"{a / b:.2f}" for a, b in zip(q_h, PAPER_Q.values())))
    print("  hall2016 q / independent q = " + ", ".join(f"{a / b:.2f}" for a, b in zip(q_h, INDEP_Q.values())))
    print(f"  physical / hall2016: Mdot_max x{m_p[1] / m_h[1]:.2f}, q " + ", ".join(f"x{a / b:.2f}" for a, b in zip(q_p, q_h)))


if __name__ == "__main__":
    main()
