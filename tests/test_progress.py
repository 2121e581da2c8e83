import io

from jaxshift.progress import Progress, track


def test_progress_reports_count_rate_and_fields():
    stream = io.StringIO()
    with Progress(4, "epoch 1", unit="batch", stream=stream, interval=0.0) as bar:
        for _ in range(4):
            bar.update(1, loss=0.123456)
    lines = stream.getvalue().strip().splitlines()
    assert lines[-1].startswith("epoch 1 [########################] 4/4 batch")
    assert "loss=0.1235" in lines[-1]


def test_track_yields_every_item():
    assert list(track(range(5), "items")) == [0, 1, 2, 3, 4]
