"""``benchmarks.common.cpu_description``: which CPU and vector ISA a benchmark ran on."""

from benchmarks.common import cpu_description

INTEL = """processor\t: 0
vendor_id\t: GenuineIntel
model name\t: Intel(R) Xeon(R) Platinum 8375C CPU @ 2.90GHz
flags\t\t: fpu sse sse2 ssse3 sse4_1 sse4_2 avx f16c avx2 fma avx512f avx512dq avx512bw

processor\t: 1
model name\t: something else that must not win
flags\t\t: fpu sse
"""

AMD = """processor\t: 0
model name\t: AMD EPYC
flags\t\t: fpu sse sse2 ssse3 fma sse4_1 sse4_2 avx avx2
"""

ARM = """processor\t: 0
Features\t: fp asimd evtstrm aes sve
CPU implementer\t: 0x41
"""


def test_widest_vector_isa_and_first_model_name():
    assert cpu_description(INTEL) == {
        "cpu_model": "Intel(R) Xeon(R) Platinum 8375C CPU @ 2.90GHz",
        "cpu_vector_isa": "avx512f",
    }
    assert cpu_description(AMD) == {"cpu_model": "AMD EPYC", "cpu_vector_isa": "avx2"}


def test_arm_features_line():
    described = cpu_description(ARM)
    assert described["cpu_vector_isa"] == "sve"


def test_no_cpuinfo_says_nothing_about_the_isa():
    assert cpu_description("")["cpu_vector_isa"] is None
