vo























w*ista]fosta]fa]fosta]ford_conf1falseord_conf1false