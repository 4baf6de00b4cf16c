#!/bin/bash
bash /work/runs27/abl.sh hclm-no-tsus /work/runs24/prg-two-stream --ablation no-tsus
bash /work/runs27/abl.sh hclm-no-seq /work/runs24/prg-two-stream --ablation no-seq
