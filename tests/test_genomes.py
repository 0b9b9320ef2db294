"""Populations and the paper's binary decoding (section 4.1, docs/design.md section 2.7)."""
import pytest
import torch

from neuroevo import BinaryEncoding, BinaryField, binary_population, real_population

# The paper's identification string: b0 in [0, 2], four roots in [-1, 1] on 7 bits, d on 2 bits.
PAPER_FIELDS = [BinaryField(7, -1, 1)] * 4 + [BinaryField(7, 0, 2), BinaryField(2, 0, 4)]


def test_decoding_is_lo_plus_k_times_range_over_two_to_the_bits():
    enc = BinaryEncoding([BinaryField(3, -1.0, 1.0), BinaryField(2, 0.0, 4.0)])
    bits = torch.tensor([[1, 0, 1, 1, 1], [0, 0, 0, 0, 0], [1, 1, 1, 0, 1]], dtype=torch.bool)
    # 101 = 5 -> -1 + 5 * 2/8 = 0.25; 11 = 3 -> 0 + 3 * 4/4 = 3; 111 = 7 -> 0.75; 01 = 1 -> 1.
    expected = torch.tensor([[0.25, 3.0], [-1.0, 0.0], [0.75, 1.0]], dtype=torch.float64)
    assert torch.equal(enc.decode(bits), expected)
    assert torch.equal(enc.decode(bits.to(torch.uint8)), expected)


def test_paper_string_is_37_bits_and_p2_decodes_to_minus_0375():
    enc = BinaryEncoding(PAPER_FIELDS)
    assert enc.n_bits == 37
    true = torch.tensor([0.75, -0.371, -0.25, 0.25, 1.0, 1.0], dtype=torch.float64)
    decoded = enc.decode(enc.encode(true))
    # -0.371 lies between the representable -0.375 and -0.359375: the paper reports -0.375.
    assert decoded[1] == -0.375
    assert torch.equal(decoded[[0, 2, 3, 4, 5]], true[[0, 2, 3, 4, 5]])
    assert PAPER_FIELDS[0].step == pytest.approx(2 / 128)  # "slightly smaller than 0.02"


def test_encode_clips_out_of_range_values_and_round_trips_representable_ones():
    enc = BinaryEncoding([BinaryField(4, 0.0, 1.0)])
    assert enc.decode(enc.encode(torch.tensor([[5.0], [-3.0]]))).flatten().tolist() == [15 / 16, 0.0]
    grid = torch.arange(16, dtype=torch.float64).unsqueeze(1) / 16
    assert torch.equal(enc.decode(enc.encode(grid)), grid)


def test_binary_and_real_populations():
    g = torch.Generator().manual_seed(0)
    bits = binary_population(500, 37, generator=g)
    assert bits.dtype == torch.bool and bits.shape == (500, 37)
    assert abs(bits.double().mean() - 0.5) < 0.02
    real = real_population(500, 61, (-10, 10), generator=g)
    assert real.shape == (500, 61) and real.min() >= -10 and real.max() <= 10
    assert real.min() < -9.9 and real.max() > 9.9  # fills the range


def test_bad_fields_and_strings_are_refused():
    with pytest.raises(ValueError, match="bits"):
        BinaryField(0, 0, 1)
    with pytest.raises(ValueError, match="lo < hi"):
        BinaryField(3, 1, 1)
    with pytest.raises(ValueError, match="length 37"):
        BinaryEncoding(PAPER_FIELDS).decode(torch.zeros(4, 36, dtype=torch.bool))
    with pytest.raises(ValueError, match="bounds"):
        real_population(3, 2, (2, 1))
