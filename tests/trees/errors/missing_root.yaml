name: missing_root
description: no root here
