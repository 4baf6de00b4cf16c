#!/bin/bash
while kill -0 5787 2>/dev/null; do sleep 10; done
bash /work/runs27/abl.sh hclm /work/runs24/prg-two-stream
