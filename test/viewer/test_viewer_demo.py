"""``edgefbg demo --view``: the printed URL serves the demo's live shapes while it runs."""

import json
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import pytest

pytestmark = pytest.mark.ros


@pytest.mark.slow
def test_demo_view_prints_a_url_that_serves_the_live_pipeline(tmp_path):
    edgefbg = Path(sys.executable).with_name('edgefbg')
    if not edgefbg.exists():
        pytest.skip('console script edgefbg not installed')
    proc = subprocess.Popen([str(edgefbg), 'demo', '--view', '--port', '0', '--seconds', '6',
                             '-o', str(tmp_path)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    lines, views, url = [], [], ""

    def poll(url):
        while proc.poll() is None:
            try:
                with urllib.request.urlopen(url + 'state.json', timeout=5) as resp:
                    views.append(json.loads(resp.read()))
            except OSError:
                return
            time.sleep(0.2)

    for line in proc.stdout:
        lines.append(line)
        if 'live view on ' in line:
            url = line.split('live view on ')[1].split()[0]
            threading.Thread(target=poll, args=(url,), daemon=True).start()
    assert proc.wait(120) == 0, ''.join(lines)[-3000:]
    assert url.startswith('http://127.0.0.1:')
    live = [v for v in views if v.get('status') == 'live']
    assert live, f'the page never showed live data ({len(views)} states polled)'
    assert live[-1]['inference'] and live[-1]['inference'][0]['model_id'].startswith('edgefbg')
    assert live[-1]['tip_error_n'] > 0            # the twin's ground truth was paired
    assert Path(tmp_path, 'summary.json').exists()  # the demo's own output is unchanged
