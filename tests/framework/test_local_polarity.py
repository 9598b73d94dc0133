"""A polarity per pixel (polarity = "local"): a grey thread that crosses a white patch on red
tissue is bright on the tissue and dark on the patch; the filter must see it on both."""

from __future__ import annotations

import numpy as np
import pytest
from suturekit.framework.imageops import local_polarity, thread_level
from suturekit.framework.plugin import StageContext
from suturekit.plugins.filters.frangi import Frangi
from suturekit.plugins.filters.sato import Sato


def thread_over_patch() -> tuple[np.ndarray, np.ndarray]:
    """BGR uint8: red tissue, a white patch on the right half's middle, a grey vertical thread
    (x 99-101) from top to bottom; and the tip (top end)."""
    image = np.zeros((160, 200, 3), np.uint8)
    image[:] = (40, 40, 170)
    image[50:110, 60:190] = (235, 235, 235)
    image[:, 99:102] = (140, 140, 140)
    return image, np.array([100.0, 3.0])


def test_thread_level_is_the_tips_extreme():
    gray = np.full((40, 40), 0.2, np.float32)
    gray[:, 19:22] = 0.7
    assert thread_level(gray, np.array([20.0, 20.0]), "bright") == pytest.approx(0.7)
    assert thread_level(gray, np.array([-50.0, 20.0]), "bright") is None


def test_local_polarity_flips_on_a_brighter_background():
    image, tip = thread_over_patch()
    gray = image.mean(axis=2).astype(np.float32) / 255
    dark = local_polarity(gray, tip, "bright")
    assert dark.shape == gray.shape and dark.dtype == bool
    assert dark[80, 130] and dark[80, 100]  # on the patch the thread would be dark
    assert not dark[10, 100] and not dark[150, 30]  # on the tissue, bright


@pytest.mark.parametrize("plugin_cls", [Frangi, Sato])
def test_local_polarity_keeps_the_thread_across_the_patch(plugin_cls):
    image, tip = thread_over_patch()
    ctx = StageContext(stage="enhance", view="left", rng=np.random.default_rng(0))
    outputs = {}
    for polarity in ("auto", "local"):
        plugin = plugin_cls(plugin_cls.Params(polarity=polarity, sigmas=(1.0, 1.5)))
        outputs[polarity] = plugin.run({"image": image, "tip": tip}, ctx)["response"]
    on_tissue, on_patch = outputs["local"][20, 100], outputs["local"][80, 100]
    assert outputs["auto"][80, 100] < 0.05 * outputs["auto"][20, 100]  # one polarity loses it
    assert on_patch > 0.3 * on_tissue > 0  # the local one does not
    assert outputs["local"][20, 100] == pytest.approx(outputs["auto"][20, 100], rel=1e-5)


def test_default_enhance_local_combines_two_passes():
    """A filter without a one-pass version gets the same result from the base class."""
    from suturekit.framework.plugin import Filter

    image, tip = thread_over_patch()
    gray = image.mean(axis=2).astype(np.float32) / 255
    dark = local_polarity(gray, tip, "bright")
    plugin = Frangi(Frangi.Params(sigmas=(1.0, 2.0)))
    one_pass = plugin.enhance_local(gray, dark)
    two_pass = Filter.enhance_local(plugin, gray, dark)
    assert np.abs(one_pass[0] - two_pass[0]).max() <= 1e-6
    assert np.array_equal(one_pass[1], two_pass[1])
