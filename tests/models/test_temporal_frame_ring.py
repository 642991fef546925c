"""FrameRing (the streaming cache's frames): its window is the newest k frames oldest first, zeros
before the first frame and for frames dropped from the time window, and a push leaves the window
read last intact; the encoder's history after a time gap holds zeros where a clip would."""
import torch

from bevstack.models.temporal.temporal_encoder import FrameRing


def test_window_is_the_newest_frames_and_survives_the_next_push():
    frames = [torch.full((2, 3), float(t + 1)) for t in range(7)]
    ring = FrameRing(3, frames[0])
    assert torch.count_nonzero(ring.window(0)) == 0
    for t, frame in enumerate(frames):
        window = ring.window(min(t, 3))
        newest = frames[max(0, t - 3):t]
        expected = torch.stack([torch.zeros(2, 3)] * (3 - len(newest)) + newest)
        assert torch.equal(window, expected), t
        ring.push(frame)
        assert torch.equal(window, expected), t  # the push wrote outside the window just read
        assert window.is_contiguous()


def test_frames_out_of_the_time_window_read_as_zeros():
    ring = FrameRing(3, torch.zeros(4))
    for t in range(5):
        ring.push(torch.full((4,), float(t + 1)))
    assert torch.equal(ring.window(3)[:, 0], torch.tensor([3.0, 4.0, 5.0]))
    assert torch.equal(ring.window(1)[:, 0], torch.tensor([0.0, 0.0, 5.0]))  # two dropped: zeros
    assert torch.equal(ring.window(3)[:, 0], torch.tensor([3.0, 4.0, 5.0]))  # ... in a copy, the ring keeps them
